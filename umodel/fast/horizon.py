"""The receding horizon of :mod:`umodel.control.horizon`, compiled (H1-H4).

:func:`horizon_solve_s` has the signature of the inverse :func:`~umodel.fast.newton.solve_s`
and stands in for it, through its address, in the step of a controller with a horizon
(``[controller] horizon = N > 1``) or one that the supervisor hands over to it (S4): it
runs the one-step inverse (Eq. 7-12, itself through its address), whose input seeds
the plan, then, while the
horizon is on, chooses ``U(t..t+N-1)`` by projected Gauss-Newton on (H1) and leaves
``U(t)`` where the inverse's input was. Everything it needs is in the record of
:mod:`umodel.fast.record` (the ``hz_*`` fields and blocks); nothing of the step changes,
and a controller without a horizon never calls it.

The arithmetic is :class:`~umodel.control.horizon.HorizonSolver` with
:meth:`~umodel.control.horizon.UModelPredictor.predict` of an ``A_0`` linear in past
outputs (ARX, no RBF part): the same start (the shifted plan, or the inverse's input
held, whichever has the lower ``J``), the same held variables, Levenberg-Marquardt term,
step bound, halving and stopping rule. Two differences, of rounding only: the
sensitivities (H4) are accumulated directly per input block, ``dY / dV`` instead of
``(dY / dU) K``, and the Gauss-Newton system, symmetric positive definite, is solved by
Cholesky instead of LU. ``tests/test_fast_horizon.py`` compares the plans.
"""

from __future__ import annotations

import math

import numpy as np

from .jit import INTERNAL, jit_disabled, njit
from .linalg import cholesky_solve
from .newton import solve_at
from .record import (F_HZ_LAM, F_HZ_REX, F_HZ_TOL, F_MAXSTEP, I_DIVERGED, I_HZ_AT,
                     I_HZ_CAP, I_HZ_HAVE, I_HZ_MAXIT, I_HZ_MOVES, I_HZ_NREF, I_HZ_ON,
                     I_HZ_RATE, I_HZ_SOLVE, I_N, I_N0, I_NA, I_NB, I_SUP, I_T, O_DF,
                     O_HZ_PLAN, O_HZ_REF, O_HZ_RMAX, O_SUP, O_TARGET, O_THETA, O_UH,
                     O_UMAX, O_UMIN, O_SPAN, O_YH, O_YHI, O_YLO)

__all__ = ["horizon_solve_s", "block_starts_into"]

_COUNT = 3           # the supervisor's re-excitations in its state block (umodel.fast.step)
#: the kernels run as plain Python (``NUMBA_DISABLE_JIT=1``): address 0 is solve_s there
_PLAIN_JIT = jit_disabled()


@njit(cache=True, **INTERNAL)
def block_starts_into(N, B, starts):
    """:func:`umodel.control.horizon.block_starts` into ``starts[:B]``."""
    for i in range(B):
        starts[i] = i + int(math.floor((N - B) * (i / B) ** 2))


@njit(cache=True, **INTERNAL)
def _project(S, I, V, B, m, up, out):
    """``HorizonSolver.project``: ``V`` (B x m) onto the limits and, when set, the rate
    bounds, block after block, into ``out``."""
    oumin, oumax, orm = I[O_UMIN], I[O_UMAX], I[O_HZ_RMAX]
    rate = I[I_HZ_RATE] == 1
    for i in range(m):
        last = up[i]
        for b in range(B):
            lo, hi = S[oumin + i], S[oumax + i]
            v = V[b, i]
            # np.clip(V, u_min, u_max), then the rate window's np.clip
            if v < lo:
                v = lo
            if v > hi:
                v = hi
            if rate:
                lo2 = max(lo, last - S[orm + i])
                hi2 = min(hi, last + S[orm + i])
                if v < lo2:
                    v = lo2
                if v > hi2:
                    v = hi2
            out[b, i] = v
            last = v


@njit(cache=True, **INTERNAL)
def _predict(S, I, p, m, deg, U, N, ym, sens, SB, block_of, B):
    """``UModelPredictor._predict_linear``: ``Y_m(t+1..t+N)`` into ``ym`` (N x p) for the
    inputs ``U`` (N x m) (H3); with ``sens`` also ``SB[k, r, b, i] = dY_m(t+k+1)_r /
    dV_(b, i)`` (H4), ``V`` the block inputs."""
    oth, n, n0 = I[O_THETA], I[I_N], I[I_N0]
    na, nb = I[I_NA], I[I_NB]
    oyh, ouh, odf = I[O_YH], I[O_UH], I[O_DF]
    cy = 1                                   # theta0 columns: [1, y lags, u powers lags]
    cu = 1 + na * p
    for k in range(N):
        for r in range(p):
            row = oth + r * n
            # w_k = c + sum_j A_j U(t+k)^j + sum_l sum_j B_lj U(t+k-1-l)^j (Eq. 14-16)
            v = S[row]
            for i in range(m):
                x = U[k, i]
                xj = x
                for j in range(deg):
                    v += S[row + n0 + j * m + i] * xj
                    xj = xj * x
            for l in range(nb):
                kk = k - 1 - l
                for i in range(m):
                    x = U[kk, i] if kk >= 0 else S[ouh + (l - k) * m + i]
                    xj = x
                    for j in range(deg):
                        v += S[row + cu + (l * deg + j) * m + i] * xj
                        xj = xj * x
            # + sum_l a_l y^(t+k-l), past predictions plus d_f beyond t (H3)
            for l in range(na):
                kk = k - 1 - l
                for q in range(p):
                    yv = ym[kk, q] + S[odf + q] if kk >= 0 else S[oyh + (l - k) * p + q]
                    v += S[row + cy + l * p + q] * yv
            ym[k, r] = v
        if not sens:
            continue
        # (H4): the direct term F'(U(t+k)) (Eq. 10), the lagged inputs', then the
        # output recursion through the a_l
        bk = block_of[k]
        for r in range(p):
            row = oth + r * n
            base = (k * p + r) * B
            for b in range(B):
                for i in range(m):
                    SB[(base + b) * m + i] = 0.0
            for i in range(m):
                x = U[k, i]
                dj = 1.0
                acc = 0.0
                for j in range(deg):
                    acc += S[row + n0 + j * m + i] * ((j + 1) * dj)
                    dj = dj * x
                SB[(base + bk) * m + i] += acc
            for l in range(nb):
                kk = k - 1 - l
                if kk < 0:
                    continue
                bl = block_of[kk]
                for i in range(m):
                    x = U[kk, i]
                    dj = 1.0
                    acc = 0.0
                    for j in range(deg):
                        acc += S[row + cu + (l * deg + j) * m + i] * ((j + 1) * dj)
                        dj = dj * x
                    SB[(base + bl) * m + i] += acc
        for l in range(min(na, k)):
            kk = k - 1 - l
            nc = (block_of[kk] + 1) * m        # the earlier row's nonzero columns
            for r in range(p):
                row = oth + r * n
                base = (k * p + r) * B * m
                for q in range(p):
                    a = S[row + cy + l * p + q]
                    src = (kk * p + q) * B * m
                    for c in range(nc):
                        SB[base + c] += a * SB[src + c]


@njit(cache=True, **INTERNAL)
def _residual(S, I, V, B, m, p, deg, N, targets, up, we, sq, U, ym, Re, Ru, sens, SB,
              block_of):
    """``HorizonSolver._residual``: ``Re`` (N p), ``Ru`` (N m) at the block inputs ``V``;
    returns ``J = |Re|^2 + |Ru|^2`` (with ``sens``, ``SB`` of :func:`_predict`)."""
    for k in range(N):
        for i in range(m):
            U[k, i] = V[block_of[k], i]
    _predict(S, I, p, m, deg, U, N, ym, sens, SB, block_of, B)
    ospan = I[O_SPAN]
    J = 0.0
    for k in range(N):
        for r in range(p):
            e = (targets[k, r] - ym[k, r]) * we[r]
            Re[k * p + r] = e
            J += e * e
    ju = 0.0
    for k in range(N):
        for i in range(m):
            prev = U[k - 1, i] if k > 0 else up[i]
            e = sq * (U[k, i] - prev) / S[ospan + i]
            Ru[k * m + i] = e
            ju += e * e
    return J + ju


@njit(cache=True, **INTERNAL)
def plan(S, I, p, m, deg, up, seed, u_out):
    """``HorizonSolver.solve`` (H1-H4) from the record: ``U(t)`` of the plan into
    ``u_out`` (``seed``, the inverse's input, when the plan is not finite)."""
    N = I[I_HZ_CAP]
    B = min(N, I[I_HZ_MOVES])
    starts = np.empty(B, np.int64)
    block_starts_into(N, B, starts)
    block_of = np.empty(N, np.int64)
    b = 0
    for k in range(N):                         # np.searchsorted(starts, k, "right") - 1
        while b + 1 < B and starts[b + 1] <= k:
            b += 1
        block_of[k] = b
    # E(t+k) = r(t+k) - d_f (H2): the preview, its last row held, or r(t+1) held
    odf, otg, oref = I[O_DF], I[O_TARGET], I[O_HZ_REF]
    nref = I[I_HZ_NREF]
    targets = np.empty((N, p))
    for k in range(N):
        for r in range(p):
            if nref > 0:
                targets[k, r] = S[oref + min(k, nref - 1) * p + r] - S[odf + r]
            else:
                targets[k, r] = S[otg + r]
    # W_e = diag(1 / y_range), the output range of the start-up (S1's)
    oylo, oyhi = I[O_YLO], I[O_YHI]
    we = np.empty(p)
    for r in range(p):
        rng = S[oyhi + r] - S[oylo + r]
        if not (math.isfinite(rng) and rng > 0):
            rng = 1.0
        we[r] = 1.0 / max(rng, 1e-12)
    lam = S[F_HZ_LAM]
    sq = math.sqrt(lam)
    oumin, oumax, ospan, oplan = I[O_UMIN], I[O_UMAX], I[O_SPAN], I[O_HZ_PLAN]
    nv = B * m
    U = np.empty((N, m))
    ym = np.empty((N, p))
    Re = np.empty(N * p)
    Ru = np.empty(N * m)
    SB = np.empty(N * p * nv)
    V = np.empty((B, m))
    W = np.empty((B, m))
    Vn = np.empty((B, m))
    # the start: the last plan shifted by one sample, or the input held
    for bb in range(B):
        for i in range(m):
            if I[I_HZ_HAVE] == 1:
                W[bb, i] = S[oplan + min(starts[bb] + 1, N - 1) * m + i]
            else:
                W[bb, i] = up[i]
    _project(S, I, W, B, m, up, V)
    f = _residual(S, I, V, B, m, p, deg, N, targets, up, we, sq, U, ym, Re, Ru, False,
                  SB, block_of)
    for bb in range(B):
        for i in range(m):
            W[bb, i] = seed[i]
    _project(S, I, W, B, m, up, Vn)
    f2 = _residual(S, I, Vn, B, m, p, deg, N, targets, up, we, sq, U, ym, Re, Ru, False,
                   SB, block_of)
    if f2 < f:
        V[:, :] = Vn
        f = f2
    # Ju'Ju: a block's moves are zero inside it, so Ju has a row per block start only
    # (+1 at the block, -1 at the one before), scaled by sqrt(lambda) / span
    g = np.empty(nv)
    row = np.empty(nv)
    H = np.empty((nv, nv))
    Hf = np.empty((nv, nv))
    gf = np.empty(nv)
    sf = np.empty(nv)
    free = np.empty(nv, np.int64)
    step = np.empty(nv)
    maxstep = S[F_MAXSTEP]
    tol = S[F_HZ_TOL]
    boost = 0.0
    for _ in range(I[I_HZ_MAXIT]):
        _residual(S, I, V, B, m, p, deg, N, targets, up, we, sq, U, ym, Re, Ru, True, SB,
                  block_of)
        # g = Je' Re + Ju' Ru, H = Je' Je + Ju' Ju, Je = -diag(W_e) dY/dV: summed row
        # by row of Je (contiguous), the lower triangle of H
        for c in range(nv):
            g[c] = 0.0
            for c2 in range(c + 1):
                H[c, c2] = 0.0
        for kr in range(N * p):
            w = we[kr % p]
            base = kr * nv
            e = Re[kr]
            # Y(t+k+1) does not depend on the blocks that start after sample k
            nc = (block_of[kr // p] + 1) * m
            for c in range(nc):
                row[c] = w * SB[base + c]
            for c in range(nc):
                jc = row[c]
                g[c] -= jc * e
                for c2 in range(c + 1):
                    H[c, c2] += jc * row[c2]
        for bb in range(B):
            for i in range(m):
                sp = S[ospan + i]
                c = bb * m + i
                ru = Ru[starts[bb] * m + i]
                if bb + 1 < B:
                    ru -= Ru[starts[bb + 1] * m + i]
                g[c] += sq / sp * ru
                d = lam / (sp * sp)
                H[c, c] += d * (2.0 if bb + 1 < B else 1.0)
                if bb > 0:
                    H[c, c - m] -= d
        for c in range(nv):
            for c2 in range(c + 1, nv):
                H[c, c2] = H[c2, c]
        # projected Newton: hold the variables a limit stops (gradient points out)
        nf = 0
        for bb in range(B):
            for i in range(m):
                c = bb * m + i
                x = V[bb, i]
                held = ((x <= S[oumin + i] and g[c] > 0)
                        or (x >= S[oumax + i] and g[c] < 0))
                if not held:
                    free[nf] = c
                    nf += 1
        if nf == 0:
            break
        tr = 0.0
        for a in range(nf):
            tr += H[free[a], free[a]]
        scale = max(tr / nf, 1e-300)
        lm = max(1e-9, boost) * scale
        for a in range(nf):
            for a2 in range(nf):
                Hf[a, a2] = H[free[a], free[a2]]
            Hf[a, a] += lm
            gf[a] = -g[free[a]]
        if not cholesky_solve(Hf, nf, gf, sf):
            break
        for c in range(nv):
            step[c] = 0.0
        for a in range(nf):
            step[free[a]] = sf[a]
        big = 0.0
        for bb in range(B):
            for i in range(m):
                big = max(big, abs(step[bb * m + i]) / (maxstep * S[ospan + i]))
        if big > 1.0:
            for c in range(nv):
                step[c] = step[c] / big
        alpha = 1.0
        improved = False
        fn = f
        for _h in range(16):
            for bb in range(B):
                for i in range(m):
                    W[bb, i] = V[bb, i] + alpha * step[bb * m + i]
            _project(S, I, W, B, m, up, Vn)
            fn = _residual(S, I, Vn, B, m, p, deg, N, targets, up, we, sq, U, ym, Re, Ru,
                           False, SB, block_of)
            if fn < f:
                improved = True
                break
            alpha *= 0.5
        boost = max(10.0 * boost, 1e-3) if alpha < 1.0 else 0.1 * boost
        if not improved:
            break
        # a shortened step's small decrease is no sign of a minimum: only a full step's
        done = alpha == 1.0 and f - fn <= tol * f
        V[:, :] = Vn
        f = fn
        if done:
            break
    for k in range(N):
        for i in range(m):
            S[oplan + k * m + i] = V[block_of[k], i]
    fin = True                                   # U(t), the input applied, is finite
    for i in range(m):
        if not math.isfinite(V[0, i]):
            fin = False
    I[I_HZ_HAVE] = 1
    for i in range(m):
        u_out[i] = V[0, i] if fin else seed[i]


@njit(cache=True)
def horizon_solve_s(S, I, p, m, deg, scale, ou0, ouo):
    """The inverse of a controller with a receding horizon (the signature and result of
    :func:`~umodel.fast.newton.solve_s`): the one-step inverse from ``S[ou0:]``, then,
    while the horizon is on (``hz_on``, or from the hand-over sample ``hz_at``), the
    plan's first input into ``S[ouo:]`` (``UModelIMC.step`` and ``UModelIMC._plan``).
    The one-step inverse is the one at the address ``hz_solve`` of the record (the
    generic :func:`~umodel.fast.newton.solve_s` or one specialised on the shape), which
    :class:`~umodel.fast.FastIMC` sets in each process."""
    if I[I_HZ_SOLVE] == 0 and not _PLAIN_JIT:
        # a record without the inverse's address (not made by FastIMC): no call through
        # a null address; the step holds the input and declares divergence
        for i in range(m):
            S[ouo + i] = S[ou0 + i]
        I[I_DIVERGED] = 1
        return math.inf, False, False
    # Eq. 7-12, through its address (compiled on its own, not again in here)
    res, conv, sing = solve_at(I[I_HZ_SOLVE])(S, I, p, m, deg, scale, ou0, ouo)
    if I[I_HZ_ON] == 0 and I[I_HZ_AT] >= 0 and I[I_T] >= I[I_HZ_AT]:
        I[I_HZ_ON] = 1                          # S4: UModelIMC._hand_over, no plan yet
        I[I_HZ_HAVE] = 0
        if I[I_SUP] == 1:
            S[F_HZ_REX] = S[I[O_SUP] + _COUNT]
    if I[I_HZ_ON] == 0:
        return res, conv, sing
    if I[I_SUP] == 1 and S[I[O_SUP] + _COUNT] != S[F_HZ_REX]:
        I[I_HZ_HAVE] = 0                        # S3 re-opened: UModelIMC._reopen
        S[F_HZ_REX] = S[I[O_SUP] + _COUNT]
    seed = np.empty(m)
    up = np.empty(m)
    fin = True
    for i in range(m):
        seed[i] = S[ouo + i]
        up[i] = S[ou0 + i]
        if not math.isfinite(seed[i]):
            fin = False
    if not fin:                   # the step's rule for a non-finite inverse, then the plan
        for i in range(m):
            seed[i] = up[i]
        I[I_DIVERGED] = 1
    out = np.empty(m)
    plan(S, I, p, m, deg, up, seed, out)
    for i in range(m):
        S[ouo + i] = out[i]
    return res, conv, sing
