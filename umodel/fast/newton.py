"""The inverse of the U-model, compiled: damped Newton-Raphson with restarts.

``umodel.inversion.NewtonSolver.solve`` on the blocks of a packed controller
(:mod:`umodel.fast.record`): the model solved is in ``n_c``, ``n_e`` (the target) and
``n_a`` (the ``A_j``), every scratch vector in an ``n_*`` block, and the inputs are
offsets into ``S``. The kernels index ``S`` directly: every array handed to a compiled
call, and every view, costs a reference-count increment and decrement (atomic), which
would dominate an iteration if each helper took its vectors as separate arrays.

The model's sizes ``p``, ``m``, ``deg`` are arguments, not reads of ``I``: numba
compiles the kernels once for run-time sizes and once more for each shape given as
literals (:mod:`umodel.fast.specialise`).
"""

from __future__ import annotations

import math

import numpy as np

from .constants import (BOOST_FLOOR, BOOST_MIN, GRID_CANDIDATES, GRID_MAX_INPUTS,
                        PROBE_ITER, STALL)
from .grid import grid_search_s
from .jit import INTERNAL, jit_disabled, maxabs, njit
from .linalg import inverse, lu_solve, pinv_apply, svals, svals_2x2
from .record import (F_MAXSTEP, F_REG, F_SCOND, F_TOL, I_COOLDOWN, I_DEG, I_HAS_LINV,
                     I_M, I_MAXIT, I_N0, I_P, I_RCOOL, I_REMEDY, I_RESTARTS, O_LINV,
                     O_N_A, O_N_C, O_N_E, O_N_F, O_N_FN, O_N_G, O_N_J, O_N_JT, O_N_LEAD,
                     O_N_RHS, O_N_S, O_N_START, O_N_STEP, O_N_SU, O_N_SV, O_N_U, O_N_UN,
                     O_SPAN, O_U_NEW, O_UMAX, O_UMIN, O_G_CAND, REM_PINV, REM_REGULARIZE)

__all__ = ["newton_solve", "solve_s", "solve_at", "solve_type", "solve_signature",
           "solve_address"]


@njit(cache=True, inline="always")
def _eval_res(S, oc, oE, oA, deg, p, m, ou, oF):
    """``S[oF:] = F(U) - E`` at ``U = S[ou:]``: ``UModel.evaluate`` (Eq. 5, repeated
    products for the powers) minus the target; returns ``||F(U) - E||_2``
    (``newton._norm``: squares summed in order)."""
    for r in range(p):
        acc = S[oc + r]
        for j in range(deg):
            s = 0.0
            for i in range(m):
                ui = S[ou + i]
                uj = ui
                for _ in range(j):
                    uj = uj * ui
                s += S[oA + (j * p + r) * m + i] * uj
            acc += s
        S[oF + r] = acc - S[oE + r]
    s2 = S[oF] * S[oF]
    for r in range(1, p):
        s2 += S[oF + r] * S[oF + r]
    return math.sqrt(s2)


@njit(cache=True, inline="always")
def _jac(S, oA, deg, p, m, ou, oJ):
    """``F'(U) = sum_j j A_j diag(U^{j-1})`` (Eq. 10, 37; ``UModel.jacobian``) into
    ``S[oJ:]`` (p x m, row-major) at ``U = S[ou:]``; returns
    ``||jacobian(|A|, |U|)||_F``, the size of the terms summed into ``F'(U)``
    (``NewtonSolver._newton``)."""
    sq = 0.0
    for r in range(p):
        for i in range(m):
            acc = 0.0
            acc_abs = 0.0
            ui = S[ou + i]
            au = abs(ui)
            uj = 1.0                      # U^j by repeated products, as the reference
            vj = 1.0
            for j in range(deg):
                if j > 0:                 # (no power past the last: no spurious overflow)
                    uj = uj * ui
                    vj = vj * au
                t = S[oA + (j * p + r) * m + i]
                acc += ((j + 1) * t) * uj
                acc_abs += ((j + 1) * abs(t)) * vj
            S[oJ + r * m + i] = acc
            sq += acc_abs * acc_abs
    return math.sqrt(sq)


@njit(cache=True, inline="always")
def _svals_s(S, I, oJ, p, m, q):
    """:func:`~umodel.fast.linalg.svals` of ``J = S[oJ:]`` (p x m): closed form for 1 x 1
    and 2 x 2, else the Jacobi SVD on views of the ``n_*`` scratch."""
    for k in range(p * m):
        if not math.isfinite(S[oJ + k]):
            return np.nan, np.nan, False
    if p == 1 and m == 1:
        a = abs(S[oJ])
        return a, a, True
    if p == 2 and m == 2:
        return svals_2x2(S[oJ], S[oJ + 1], S[oJ + 2], S[oJ + 3])
    oJT, oU, os, oV = I[O_N_JT], I[O_N_SU], I[O_N_S], I[O_N_SV]
    return svals(S[oJ:oJ + p * m].reshape((p, m)), p, m,
                 S[oJT:oJT + p * m].reshape((m, p)),
                 S[oU:oU + q * q].reshape((q, q)), S[os:os + q],
                 S[oV:oV + q * q].reshape((q, q)))


@njit(cache=True, inline="always")
def _newton_step(S, I, q, p, m, scale, boost):
    """Newton correction ``H`` (Eq. 11) with the singular remedy (``NewtonSolver._step``),
    from ``J``, ``F`` into the block ``n_step``.

    ``J`` is singular when its smallest singular value is at most
    ``max(s_max, scale) / singular_cond`` (``scale``: from :func:`_jac`); the pinv
    remedy cuts singular values at that same level.
    """
    oF, ostep, os, orhs = I[O_N_F], I[O_N_STEP], I[O_N_S], I[O_N_RHS]
    oJ, oJT, oU, oV, oG = I[O_N_J], I[O_N_JT], I[O_N_SU], I[O_N_SV], I[O_N_G]
    smax, smin, finite = _svals_s(S, I, oJ, p, m, q)
    ref = (smax if not scale > smax else scale) if finite else np.inf
    cut = ref / S[F_SCOND]
    singular = (not math.isfinite(ref)) or smin <= cut
    rcond = min(cut / smax, 1.0) if (math.isfinite(ref) and smax > 0) else 1.0
    remedy = I[I_REMEDY]
    if remedy == REM_REGULARIZE:
        tr = 0.0
        for i in range(m):
            for k in range(m):
                g = 0.0
                for r in range(p):
                    g += S[oJ + r * m + i] * S[oJ + r * m + k]
                S[oG + i * m + k] = g
            acc = 0.0
            for r in range(p):
                acc += S[oJ + r * m + i] * S[oF + r]
            S[orhs + i] = acc
        for i in range(m):
            tr += S[oG + i * m + i]
        lam = S[F_REG] * max(tr / m, 1e-300)
        if singular:
            lam = max(lam, 1e-3 * tr / m, 1e-12)
        lam = max(lam, boost * tr / m)
        for i in range(m):
            S[oG + i * m + i] += lam
        ok = lu_solve(S, oG, orhs, ostep, m)
        for i in range(m):
            S[ostep + i] = -S[ostep + i] if ok else np.nan
        return singular
    # the other remedies on views (each costs a little; the default is above)
    J = S[oJ:oJ + p * m].reshape((p, m))
    F = S[oF:oF + q]
    step = S[ostep:ostep + q]
    JT = S[oJT:oJT + p * m].reshape((m, p))
    U = S[oU:oU + q * q].reshape((q, q))
    V = S[oV:oV + q * q].reshape((q, q))
    s = S[os:os + q]
    if remedy == REM_PINV or p != m:
        pinv_apply(J, p, m, rcond, F, step, JT, U, s, V)
        for i in range(m):
            step[i] = -step[i]
        return singular
    # "previous": invert J while it is well conditioned, else reuse the last inverse
    LINV = S[I[O_LINV]:I[O_LINV] + m * p].reshape((m, p))
    if not singular:
        if inverse(J, m, S[oG:oG + m * m].reshape((m, m)), LINV):
            I[I_HAS_LINV] = 1
        else:  # the reference's np.linalg.inv would raise here; cond said regular
            singular = True
    if singular and I[I_HAS_LINV] == 0:
        pinv_apply(J, p, m, rcond, F, step, JT, U, s, V)
        for i in range(m):
            step[i] = -step[i]
        return True
    for i in range(m):
        acc = 0.0
        for r in range(p):
            acc += LINV[i, r] * F[r]
        step[i] = -acc
    return singular


@njit(cache=True, **INTERNAL)
def _newton(S, I, p, m, deg, ou0, scale, maxit):
    """Damped, projected Newton-Raphson from ``u0 = S[ou0:]``, at most ``maxit``
    iterations (Eq. 8-12; ``NewtonSolver._newton``).

    Leaves the result in the block ``n_u`` and returns ``(residual, iterations,
    converged, singular)``.
    """
    q = max(p, m)
    tol, max_step = S[F_TOL], S[F_MAXSTEP]
    ou, oF, oFn, oun, ostep = I[O_N_U], I[O_N_F], I[O_N_FN], I[O_N_UN], I[O_N_STEP]
    oJ, oc, oE, oA = I[O_N_J], I[O_N_C], I[O_N_E], I[O_N_A]
    oumin, oumax, ospan = I[O_UMIN], I[O_UMAX], I[O_SPAN]
    for i in range(m):
        v = S[ou0 + i]
        if v < S[oumin + i]:
            v = S[oumin + i]
        if v > S[oumax + i]:
            v = S[oumax + i]
        S[ou + i] = v
    res = _eval_res(S, oc, oE, oA, deg, p, m, ou, oF)
    singular = False
    it = 0
    boost = 0.0
    while it < maxit and res > tol * scale:
        it += 1
        # J, and the size of the terms summed into it: J ~ 0 by cancellation is singular
        j_scale = _jac(S, oA, deg, p, m, ou, oJ)
        if _newton_step(S, I, q, p, m, j_scale, boost):
            singular = True
        # trust region: no input moves more than max_step of its range
        big = abs(S[ostep]) / (max_step * S[ospan])
        for i in range(1, m):
            b = abs(S[ostep + i]) / (max_step * S[ospan + i])
            if b > big or math.isnan(b):
                if not math.isnan(big):
                    big = b
        if big > 1.0:
            for i in range(m):
                S[ostep + i] = S[ostep + i] / big
        # damping: halve until the residual does not grow
        alpha = 1.0
        res_new = np.nan
        for _ in range(8):
            for i in range(m):
                v = S[ou + i] + alpha * S[ostep + i]
                if v < S[oumin + i]:
                    v = S[oumin + i]
                if v > S[oumax + i]:
                    v = S[oumax + i]
                S[oun + i] = v
            res_new = _eval_res(S, oc, oE, oA, deg, p, m, oun, oFn)
            if res_new <= res:
                break
            alpha *= 0.5
        # adaptive Levenberg-Marquardt lambda (NewtonSolver._newton)
        if alpha < 1.0:
            boost = max(10.0 * boost, BOOST_MIN)
        else:
            boost = 0.1 * boost if boost > BOOST_FLOOR else 0.0
        same = True
        for i in range(m):
            if S[oun + i] != S[ou + i]:
                same = False
        if res_new > res or same:
            break  # no descent left: closest point found (limit or local minimum)
        stalled = res - res_new <= STALL * res
        for i in range(m):
            S[ou + i] = S[oun + i]
        for r in range(p):
            S[oF + r] = S[oFn + r]
        res = res_new
        if stalled:
            break  # a stationary point (an unreachable target's closest point)
    return res, it, res <= tol * scale, singular


@njit(cache=True, inline="always")
def _keep_better(S, ou, ouo, m, res, conv, sing, best_res, best_conv, best_sing):
    """``NewtonSolver._better``: the result at ``u = S[ou:]`` replaces the best one (in
    ``S[ouo:]``) if its residual is clearly lower; returns the best ``(residual,
    converged, singular)``."""
    if res < best_res * (1 - 1e-12):
        for i in range(m):
            S[ouo + i] = S[ou + i]
        return res, conv, best_sing or sing
    return best_res, best_conv, best_sing


@njit(cache=True, **INTERNAL)
def solve_s(S, I, p, m, deg, scale, ou0, ouo):
    """``NewtonSolver.solve`` of the model in the blocks ``n_c``, ``n_e``, ``n_a``, from
    ``u0 = S[ou0:]``: warm start, then (not converged) a global search over a grid of
    the limits and restarts from its ``GRID_CANDIDATES`` best points in different
    basins (more than four inputs: from the centre and the centre moved along each
    axis); the best input goes to ``S[ouo:]``. Returns ``(residual, converged,
    singular)``."""
    ou, ostart, olead = I[O_N_U], I[O_N_START], I[O_N_LEAD]
    oumin, oumax, ospan = I[O_UMIN], I[O_UMAX], I[O_SPAN]
    maxit = I[I_MAXIT]
    best_res, _, best_conv, best_sing = _newton(S, I, p, m, deg, ou0, scale, maxit)
    for i in range(m):
        S[ouo + i] = S[ou + i]
    if best_conv or I[I_RESTARTS] == 0:
        return best_res, best_conv, best_sing
    if I[I_COOLDOWN] > 0:
        I[I_COOLDOWN] -= 1
        return best_res, best_conv, best_sing
    warm_res = best_res
    if m <= GRID_MAX_INPUTS:
        # global search: the best grid points away from the warm start's result, in
        # different basins (NewtonSolver._restart_points)
        n_starts = grid_search_s(S, I, p, m, deg, ouo, GRID_CANDIDATES)
    else:
        n_starts = 1 + 2 * m
    # probes of PROBE_ITER iterations; the one of least residual (the first of equal
    # ones, never a NaN) runs on to the cap (NewtonSolver.solve)
    probe_iter = min(PROBE_ITER, maxit)
    ocand = I[O_G_CAND]
    lead_res = np.inf
    lead_it = -1
    for k in range(n_starts):
        if m <= GRID_MAX_INPUTS:
            for i in range(m):
                S[ostart + i] = S[ocand + k * m + i]
        else:
            for i in range(m):
                mid = 0.5 * (S[oumin + i] + S[oumax + i])
                quarter = 0.25 * S[ospan + i]
                if k == 0:
                    S[ostart + i] = mid
                else:
                    axis = (k - 1) // 2
                    sign = -1.0 if (k - 1) % 2 == 0 else 1.0
                    S[ostart + i] = mid + (sign if i == axis else 0.0) * quarter
        res, it, conv, sing = _newton(S, I, p, m, deg, ostart, scale, probe_iter)
        best_res, best_conv, best_sing = _keep_better(S, ou, ouo, m, res, conv, sing,
                                                      best_res, best_conv, best_sing)
        if best_conv:
            break
        if res < lead_res:
            lead_res, lead_it = res, it
            for i in range(m):
                S[olead + i] = S[ou + i]
    if (not best_conv and lead_it == probe_iter and maxit > probe_iter
            and lead_res <= best_res):
        res, _, conv, sing = _newton(S, I, p, m, deg, olead, scale, maxit - probe_iter)
        best_res, best_conv, best_sing = _keep_better(S, ou, ouo, m, res, conv, sing,
                                                      best_res, best_conv, best_sing)
    useful = best_conv or best_res < 0.99 * warm_res
    I[I_COOLDOWN] = 0 if useful else I[I_RCOOL]
    return best_res, best_conv, best_sing


def solve_signature():
    """The argument types :func:`solve_s` is compiled for, as an entry point of its own
    (:mod:`umodel.fast.prepare`)."""
    from numba import types as T
    return (T.Array(T.float64, 1, "C"), T.Array(T.int64, 1, "C"), T.int64, T.int64,
            T.int64, T.float64, T.int64, T.int64)


def solve_type():
    """The first-class function type of :func:`solve_s` (its signature)."""
    from numba import types as T
    return T.FunctionType(T.Tuple((T.float64, T.boolean, T.boolean))(*solve_signature()))


#: under ``NUMBA_DISABLE_JIT=1``: the plain functions :func:`solve_address` numbered
#: (1, 2, ...), for :func:`solve_at`; 0 is :func:`solve_s`
_PLAIN: list = []

if jit_disabled():
    def solve_at(address):
        """Under ``NUMBA_DISABLE_JIT=1``: the plain function numbered ``address`` by
        :func:`solve_address` (:func:`solve_s` for 0)."""
        return _PLAIN[address - 1] if address > 0 else solve_s
else:
    from numba import types as _T
    from numba.core import cgutils as _cgutils
    from numba.extending import intrinsic as _intrinsic

    @_intrinsic
    def solve_at(typingctx, address):
        """The inverse at the machine address ``address`` (an int64: the compiled
        :func:`solve_s`, or one specialised on a shape, :mod:`umodel.fast.specialise`;
        :func:`solve_address`) as a first-class function of :func:`solve_type`.

        The step calls the inverse through it, so the inverse's code is compiled once,
        on its own, and not again inside the step (numba links a callee's code into
        its caller and optimises and generates it there again). The address is an
        argument of the step, never a constant of its cached code. The call goes
        through numba's own calling convention (the ``jit_addr`` of numba's function
        model), as a call of a first-class function does."""
        ftype = solve_type()

        def codegen(context, builder, signature, args):
            fn = _cgutils.create_struct_proxy(ftype)(context, builder)
            voidptr = context.get_value_type(_T.voidptr)
            fn.c_addr = context.get_constant_null(_T.voidptr)
            fn.py_addr = context.get_constant_null(_T.voidptr)
            fn.jit_addr = builder.inttoptr(args[0], voidptr)
            return fn._getvalue()
        return ftype(_T.int64), codegen


_ADDRESS: dict = {}


def solve_address(dispatcher=None) -> int:
    """The machine address of ``dispatcher`` (by default :func:`solve_s`) compiled for
    :func:`solve_signature`, for :func:`solve_at`; compiled, or loaded from the disk
    cache, on first use. Under ``NUMBA_DISABLE_JIT=1``, where nothing is compiled, a
    number that :func:`solve_at` maps back to the plain function (0 for
    :func:`solve_s`)."""
    dispatcher = solve_s if dispatcher is None else dispatcher
    if not hasattr(dispatcher, "compile"):
        if dispatcher is solve_s:
            return 0
        if dispatcher not in _PLAIN:
            _PLAIN.append(dispatcher)
        return _PLAIN.index(dispatcher) + 1
    if dispatcher not in _ADDRESS:
        from .._jitcache import kernel_opt
        sig = solve_signature()
        with kernel_opt():
            dispatcher.compile(sig)
        cres = dispatcher.overloads[sig]   # held by the dispatcher: the code stays alive
        _ADDRESS[dispatcher] = int(cres.library.get_pointer_to_function(
            cres.fndesc.llvm_func_name))
    return _ADDRESS[dispatcher]


@njit(cache=True)
def newton_solve(S, I, c, theta, target, u0, u_out):
    """``NewtonSolver.solve`` of the model ``c``, ``theta`` (the ``A_j`` are its columns
    after the ``n0`` of ``A_0``) for ``target`` from ``u0``, with the limits and settings
    of the packed controller ``(S, I)``, whose scratch blocks it uses: the best input
    into ``u_out``. Returns ``(residual, converged, singular)``."""
    p, m, deg, n0 = I[I_P], I[I_M], I[I_DEG], I[I_N0]
    oc, oE, oA = I[O_N_C], I[O_N_E], I[O_N_A]
    for r in range(p):
        S[oc + r] = c[r]
        S[oE + r] = target[r]
        for j in range(deg):
            for i in range(m):
                S[oA + (j * p + r) * m + i] = theta[r, n0 + j * m + i]
    ostart, ouo = I[O_N_START], I[O_U_NEW]     # the warm start is read before a restart
    for i in range(m):
        S[ostart + i] = u0[i]
    scale = 1.0 + maxabs(target, p)
    out = solve_s(S, I, p, m, deg, scale, ostart, ouo)
    for i in range(m):
        u_out[i] = S[ouo + i]
    return out
