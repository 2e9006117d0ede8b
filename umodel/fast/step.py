"""One sample of the adaptive U-model IMC, compiled (``UModelIMC.step``).

The step reads and writes the blocks of a packed controller (:mod:`umodel.fast.record`,
packed by :mod:`umodel.fast.layout`) at their offsets (no reshapes), except in the RLS
update, whose two n x n loops run over views of ``S``: LLVM vectorises a loop over a
view and not the same loop over offsets into ``S``. Its parts: the estimation of
``Theta`` (Eq. 17, the rate rules of Eq. 25, 36, 38, RLS), the filtered model error
and ``phi_0`` (Eq. 14, :mod:`umodel.fast.features`), the start-up excitation or the
inverse (Eq. 7-12, :mod:`umodel.fast.newton`) and the next prediction (Eq. 16).
"""

from __future__ import annotations

import math

import numpy as np

from .constants import YPRIME_FLOOR
from .features import features0, predict, regressor, shift_hist
from .jit import INTERNAL, all_finite, clip1, njit, pairwise_sum
from .newton import solve_at
from .record import (F_P0, F_SUP_TOL, I_HAS_RNOW, I_NREX, I_REEXCITING, I_REX_IDX, I_SUP,
                     I_SUP_AFTER, I_SUP_STEPS, O_RNOW, O_SPAN, O_SUP, O_UPREV2)
from .record import (EST_EQ38, EST_LMS, EST_NLMS, EST_RLS, F_ALPHA, F_DIVF, F_LR,
                     F_OUT_ETA, F_PROBE_AMP, F_TRACE_CAP, F_YSCALE, I_AT_LIMIT, I_DEG,
                     I_DIVERGED, I_EST, I_EXC_IDX, I_EXCHOLD, I_EXCITING, I_HAS_EXC,
                     I_HAS_PHI, I_HAS_RBF, I_HAS_YH, I_M, I_MEASURED, I_N, I_N0, I_NAH,
                     I_NBH, I_NEXC, I_NLEV, I_P, I_PROBE_AFTER, I_REJECTED, I_SINGULAR,
                     I_STUCK, I_T, I_UNREACHABLE, I_UPDATED, O_C, O_DF, O_EXCCUR, O_GAIN,
                     O_JY, O_LEV, O_N_A, O_N_C, O_N_E, O_NOFF, O_NSCL, O_OUT_E, O_OUT_MU,
                     O_OUT_TG, O_OUT_U, O_OUT_YM, O_OUT_YP, O_P, O_PHI, O_PHI0,
                     O_PHI0_NEW, O_PPHI, O_TARGET, O_THETA, O_THETA_NEW, O_U_NEW, O_UH,
                     O_UMAX, O_UMIN, O_UPREV, O_YH, O_YHI, O_YLO, O_YMN)

__all__ = ["imc_step", "step_s", "supervise"]

# umodel.control.supervisor: STILL, PROGRESS and the positions in its state vector
_STILL = 1e-3
_PROGRESS = 0.8
_STREAK, _EPS_REF, _REMAINING, _COUNT = range(4)


@njit(cache=True, **INTERNAL)
def supervise(S, I, y, p, m):
    """One sample of the supervisor (S1-S3: ``supervisor_observe`` on the state block
    ``sup``, with ``r(t)``, ``U(t-1)``, ``U(t-2)`` of the record); whether it starts a
    re-excitation now."""
    st = I[O_SUP]
    if S[st + _REMAINING] > 0:
        return False
    oylo, oyhi, orn = I[O_YLO], I[O_YHI], I[O_RNOW]
    eps = 0.0
    for r in range(p):                                                              # S1
        rng = S[oyhi + r] - S[oylo + r]
        if not (math.isfinite(rng) and rng > 0):
            rng = 1.0
        a = abs(S[orn + r] - y[r]) / max(rng, 1e-12)
        if r == 0 or a > eps or math.isnan(a):          # np.max: NaN propagates
            if r == 0 or not math.isnan(eps):
                eps = a
    oup, oup2, oumin, oumax, osp = I[O_UPREV], I[O_UPREV2], I[O_UMIN], I[O_UMAX], I[O_SPAN]
    pinned = True
    for i in range(m):                                                              # S2
        u1, u2, lo, hi = S[oup + i], S[oup2 + i], S[oumin + i], S[oumax + i]
        still = abs(u1 - u2) <= _STILL * S[osp + i]
        same = (u1 <= lo and u2 <= lo) or (u1 >= hi and u2 >= hi)
        if not (still or same):
            pinned = False
    tol = S[F_SUP_TOL]
    if eps <= tol or not pinned or eps < _PROGRESS * S[st + _EPS_REF]:
        S[st + _STREAK], S[st + _EPS_REF] = 0.0, np.inf
        if eps > tol and pinned:
            S[st + _STREAK], S[st + _EPS_REF] = 1.0, eps
        return False
    if S[st + _STREAK] == 0:
        S[st + _EPS_REF] = eps
    S[st + _STREAK] += 1
    if S[st + _STREAK] >= I[I_SUP_AFTER]:                                           # S3
        S[st + _COUNT] += 1
        S[st + _REMAINING] = I[I_SUP_STEPS]
        S[st + _STREAK], S[st + _EPS_REF] = 0.0, np.inf
        return True
    return False


@njit(cache=True)
def imc_step(S, I, y, r_next, solve):
    """One sample of :meth:`UModelIMC.step <umodel.control.imc.UModelIMC.step>`.

    Takes ``y(t)`` and ``r(t+1)``; leaves ``U(t)`` and the step's record (``y_m``, ``e``,
    ``mu``, ``eta``, ``|y'|``, ``E(t+1)``, flags) in the output blocks of ``S`` / ``I``.
    Returns 0, or 1 without touching the state when ``y`` or ``r_next`` does not have
    ``p`` entries. The model's sizes are read from ``I`` (:func:`step_s` with sizes
    given as constants: :mod:`umodel.fast.specialise`). ``solve``: the machine address
    of the inverse, :func:`umodel.fast.newton.solve_s` compiled on its own
    (:func:`~umodel.fast.newton.solve_address`), called through it. Only that value
    may be passed: the kernel cannot check an address, and any other number crashes
    the process (:class:`~umodel.fast.FastIMC` passes it).
    """
    return step_s(S, I, y, r_next, I[I_P], I[I_M], I[I_DEG], I[I_N0], I[I_N], solve)


@njit(cache=True, **INTERNAL)
def step_s(S, I, y, r_next, p, m, deg, n0, n, solve):
    """:func:`imc_step` of a model of ``p`` outputs, ``m`` inputs, degree ``deg``, ``n0``
    and ``n`` features; ``solve``: the address of the inverse."""
    if y.shape[0] != p or r_next.shape[0] != p:
        return 1
    oth, ophi, ophi0, oup = I[O_THETA], I[O_PHI], I[O_PHI0], I[O_UPREV]
    oumin, oumax = I[O_UMIN], I[O_UMAX]
    ou, oym, oe, omu = I[O_OUT_U], I[O_OUT_YM], I[O_OUT_E], I[O_OUT_MU]
    oyp, otg, oymn, odf = I[O_OUT_YP], I[O_OUT_TG], I[O_YMN], I[O_DF]
    oyh, ouh, nah, nbh = I[O_YH], I[O_UH], I[I_NAH], I[I_NBH]
    # scratch: Theta candidate, P phi, J(U(t-1)), phi_0, c, E, U(t), the RLS gain
    owth, opphi, ojy, ofi0 = I[O_THETA_NEW], I[O_PPHI], I[O_JY], I[O_PHI0_NEW]
    oc, otarget, ounew, ogain = I[O_C], I[O_TARGET], I[O_U_NEW], I[O_GAIN]
    startup = I[I_T] < I[I_NEXC]
    osup = I[O_SUP]
    exciting = startup or (I[I_SUP] == 1 and S[osup + _REMAINING] > 0)

    for r in range(p):
        S[oym + r] = S[oymn + r]
        S[oe + r] = np.nan
        S[omu + r] = np.nan
        S[oyp + r] = np.nan
        S[otg + r] = np.nan
    S[F_OUT_ETA] = np.nan
    I[I_UPDATED] = 0
    I[I_EXCITING] = 1 if exciting else 0
    I[I_SINGULAR] = 0
    I[I_UNREACHABLE] = 0
    I[I_AT_LIMIT] = 0
    I[I_REJECTED] = 0
    I[I_REEXCITING] = 0
    if not all_finite(y, p):
        # a missing or non-finite reading: hold the input, leave the parameters alone;
        # the model advances one sample on its own prediction (UModelIMC._reject)
        I[I_REJECTED] = 1
        if I[I_HAS_PHI]:
            shift_hist(S, oyh, nah, p, ouh, nbh, m, oup)
            for r in range(p):
                S[oyh + r] = S[oymn + r] + S[odf + r]
            features0(S, I, p, m, deg, oyh, ouh, ofi0)
            regressor(S, ofi0, n0, deg, m, oup, ophi)
            predict(S, oth, n, p, ophi, oymn)
            for k in range(n0):
                S[ophi0 + k] = S[ofi0 + k]
        I[I_T] += 1
        for i in range(m):
            S[ou + i] = S[oup + i]
        return 0

    # the supervisor (umodel.control.supervisor, S1-S3), after the start-up
    reexciting = False
    if I[I_SUP] == 1 and not startup:
        if I[I_HAS_RNOW] == 1 and supervise(S, I, y, p, m):
            if I[I_EST] == EST_RLS:                 # S3: P = P(0) = p0 I (UModelIMC._reopen)
                oP, p0 = I[O_P], S[F_P0]
                for k in range(n * n):
                    S[oP + k] = 0.0
                for k in range(n):
                    S[oP + k * (n + 1)] = p0
        reexciting = S[osup + _REMAINING] > 0
    orn = I[O_RNOW]
    for r in range(p):
        S[orn + r] = r_next[r]
    I[I_HAS_RNOW] = 1
    exciting = startup or reexciting
    I[I_EXCITING] = 1 if exciting else 0
    I[I_REEXCITING] = 1 if reexciting else 0

    if startup:
        oylo, oyhi = I[O_YLO], I[O_YHI]
        for r in range(p):
            S[oylo + r] = min(S[oylo + r], y[r])
            S[oyhi + r] = max(S[oyhi + r], y[r])
        if I[I_HAS_RBF]:
            onoff, onscl = I[O_NOFF], I[O_NSCL]
            for r in range(p):
                S[onscl + r] = max(0.5 * (S[oyhi + r] - S[oylo + r]), 1e-6 * (1 + abs(y[r])))
                S[onoff + r] = 0.5 * (S[oyhi + r] + S[oylo + r])

    # 1. estimation (Eq. 17) with the regressor that predicted y(t)
    # the first sample has no prediction: take it as its own (no model error, and the
    # filtered past outputs of A_0 start from the measurement)
    if I[I_HAS_PHI] == 0:
        for r in range(p):
            S[oym + r] = y[r]
    for r in range(p):
        S[oe + r] = y[r] - S[oym + r]
    if I[I_HAS_PHI]:
        n2 = 0.0
        for k in range(n):
            n2 += S[ophi + k] * S[ophi + k]
        eta = 1.0 / n2 if n2 > 0.0 else np.inf          # Eq. 25 (rates.eta_of)
        S[F_OUT_ETA] = eta
        # F'(U(t-1)) = sum_j j A_j diag(U^{j-1}) (Eq. 10, 37), and |y'| per output
        for r in range(p):
            acc = 0.0
            for i in range(m):
                jv = 0.0
                uj = 1.0                         # U^j by repeated products (_jac_w)
                for j in range(deg):
                    if j > 0:
                        uj = uj * S[oup + i]
                    jv += ((j + 1) * S[oth + r * n + n0 + j * m + i]) * uj
                S[ojy + r * m + i] = jv
                acc += jv * jv
            S[oyp + r] = math.sqrt(acc)
        est, lr = I[I_EST], S[F_LR]
        denom = 1.0
        if est == EST_RLS:
            # P phi summed over k in order for every r, as columns of P: P is exactly
            # symmetric (P0 = delta I, every update below is), so column k is row k,
            # and the inner loop runs over contiguous memory (vectorised; same sums)
            # (views, not offsets into S: LLVM vectorises loops over views)
            Pm = S[I[O_P]:I[O_P] + n * n]
            pp = S[opphi:opphi + n]
            for r in range(n):
                pp[r] = 0.0
            for k in range(n):
                base = k * n
                fk = S[ophi + k]
                for r in range(n):
                    pp[r] += Pm[base + r] * fk
            denom = 0.0
            for k in range(n):
                denom += S[ophi + k] * S[opphi + k]
            denom = lr + denom
            for k in range(n):                           # gain k = P phi / denom, once
                S[ogain + k] = S[opphi + k] / denom
            for r in range(p):
                er = S[oe + r]
                for k in range(n):
                    S[owth + r * n + k] = S[oth + r * n + k] + er * S[ogain + k]
        else:
            for r in range(p):
                if est == EST_LMS:
                    mu = lr
                elif est == EST_NLMS:
                    mu = lr * eta
                elif est == EST_EQ38:                  # y' = 1 while exciting (UModelIMC)
                    mu = lr * 2.0 * eta * (1.0 if exciting else abs(S[oyp + r]))
                else:
                    mu = lr * 2.0 * eta / (1.0 if exciting else
                                           max(abs(S[oyp + r]), YPRIME_FLOOR))
                S[omu + r] = mu
                g = mu * S[oe + r]
                for k in range(n):
                    S[owth + r * n + k] = S[oth + r * n + k] + g * S[ophi + k]
        finite = True
        for k in range(p * n):
            if not math.isfinite(S[owth + k]):
                finite = False
        if finite:
            for k in range(p * n):
                S[oth + k] = S[owth + k]
            I[I_UPDATED] = 1
            if est == EST_RLS:
                # P <- (P - k Pphi' + (P - k Pphi')') (0.5 / lam), trace capped
                # (rls_update: the same operations), row by row over contiguous memory:
                # P[k, i] is P[i, k] (P exactly symmetric), so each entry reads only
                # itself and the result is the reference's bit for bit (and exactly
                # symmetric again)
                oP = I[O_P]
                Pm = S[oP:oP + n * n]
                pp = S[opphi:opphi + n]
                gv = S[ogain:ogain + n]
                h = 0.5 / lr
                for i in range(n):
                    gi, pi = gv[i], pp[i]
                    base = i * n
                    for k in range(n):
                        a = Pm[base + k]
                        Pm[base + k] = ((a - gi * pp[k]) + (a - gv[k] * pi)) * h
                for i in range(n):
                    S[ogain + i] = S[oP + i * (n + 1)]
                tr = pairwise_sum(S[ogain:ogain + n], n)
                cap = S[F_TRACE_CAP]
                if tr > cap:
                    f = cap / tr
                    for k in range(n * n):
                        S[oP + k] *= f
        else:
            I[I_DIVERGED] = 1  # the update is rejected: no NaN in the model

    # 2. model error, filtered (the IMC feedback path)
    alpha = S[F_ALPHA]
    for r in range(p):
        d = y[r] - S[oym + r]
        S[odf + r] = S[odf + r] + alpha * (d - S[odf + r])
    # past data for A_0 (Eq. 14)
    measured = exciting or I[I_MEASURED] == 1
    shift_hist(S, oyh, nah, p, ouh, nbh, m, oup)
    for r in range(p):
        S[oyh + r] = y[r] if measured else S[oym + r] + S[odf + r]
    if I[I_HAS_YH] == 0:
        for lag in range(1, nah):
            for r in range(p):
                S[oyh + lag * p + r] = S[oyh + r]
        I[I_HAS_YH] = 1
    features0(S, I, p, m, deg, oyh, ouh, ofi0)

    # 3.-4. controller input and inverse (Eq. 7-12)
    for r in range(p):
        S[otarget + r] = r_next[r] - S[odf + r]
        S[otg + r] = S[otarget + r]
    if exciting:
        # random staircase of pre-drawn levels (UModelIMC._excitation): the start-up's,
        # then, re-exciting, the supervisor's pool (Supervisor.level), which follows the
        # levels the start-up took in the generator's stream
        ocur = I[O_EXCCUR]
        if I[I_HAS_EXC] == 0 or I[I_T] % I[I_EXCHOLD] == 0:
            if startup:
                j = min(I[I_EXC_IDX], I[I_NLEV] - 1)
                I[I_EXC_IDX] += 1
            else:
                j = I[I_EXC_IDX] + I[I_REX_IDX] % I[I_NREX]
                I[I_REX_IDX] += 1
            olev = I[O_LEV] + j * m
            for i in range(m):
                S[ocur + i] = S[olev + i]
            I[I_HAS_EXC] = 1
        for i in range(m):
            S[ounew + i] = S[ocur + i]
    else:
        for r in range(p):                               # c = Theta[:, :n0] phi_0
            acc = 0.0
            for k in range(n0):
                acc += S[oth + r * n + k] * S[ofi0 + k]
            S[oc + r] = acc
        woc, woE, woA = I[O_N_C], I[O_N_E], I[O_N_A]         # the model to invert
        for r in range(p):
            S[woc + r] = S[oc + r]
            S[woE + r] = S[otarget + r]
            for j in range(deg):
                for i in range(m):
                    S[woA + (j * p + r) * m + i] = S[oth + r * n + n0 + j * m + i]
        mx = abs(S[otarget])
        for r in range(1, p):
            a = abs(S[otarget + r])
            if a > mx or math.isnan(a):
                if not math.isnan(mx):
                    mx = a
        inverse = solve_at(solve)                # Eq. 7-12, compiled on its own
        _, conv, sing = inverse(S, I, p, m, deg, 1.0 + mx, oup, ounew)
        I[I_SINGULAR] = 1 if sing else 0
        I[I_UNREACHABLE] = 0 if conv else 1
        fin = True
        for i in range(m):
            if not math.isfinite(S[ounew + i]):
                fin = False
        if not fin:
            for i in range(m):
                S[ounew + i] = S[oup + i]
            I[I_DIVERGED] = 1
        I[I_STUCK] = I[I_STUCK] + 1 if not conv else 0
        if I[I_PROBE_AFTER] > 0 and I[I_STUCK] >= I[I_PROBE_AFTER]:
            # square wave of period 2 (2 + i) on input i, clipped (UModelIMC._probe)
            amp = S[F_PROBE_AMP]
            for i in range(m):
                sign = 1.0 if (I[I_STUCK] // (2 + i)) % 2 == 0 else -1.0
                span_i = S[oumax + i] - S[oumin + i]
                S[ounew + i] = clip1(S[ounew + i] + amp * span_i * sign, S[oumin + i],
                                      S[oumax + i])
    at_limit = 0
    for i in range(m):
        if S[ounew + i] <= S[oumin + i] or S[ounew + i] >= S[oumax + i]:
            at_limit = 1
    I[I_AT_LIMIT] = at_limit
    regressor(S, ofi0, n0, deg, m, ounew, ophi)
    predict(S, oth, n, p, ophi, oymn)                 # y_m(t+1) = Theta phi (Eq. 16)
    # a prediction off the scale of everything measured: diverged (UModelIMC.step)
    ysc = S[F_YSCALE]
    for r in range(p):
        ysc = max(ysc, abs(y[r]))
    S[F_YSCALE] = ysc
    bound = S[F_DIVF] * (1.0 + ysc)
    for r in range(p):
        if not abs(S[oymn + r]) <= bound:
            I[I_DIVERGED] = 1
    for k in range(n0):
        S[ophi0 + k] = S[ofi0 + k]
    if reexciting:                                       # Supervisor.tick
        S[osup + _REMAINING] -= 1
    oup2 = I[O_UPREV2]
    for i in range(m):
        S[oup2 + i] = S[oup + i]
        S[oup + i] = S[ounew + i]
        S[ou + i] = S[ounew + i]
    I[I_HAS_PHI] = 1
    I[I_T] += 1
    return 0

