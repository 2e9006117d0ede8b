"""Compiled kernels of the adaptive U-model IMC loop (numba, ``cache=True``).

One definition of the hot path, written as plain Python on flat ``float64`` / ``int64``
arrays, so that it runs compiled by numba and, unchanged, as plain Python with
``NUMBA_DISABLE_JIT=1`` (STYLE.md item 11). The readable reference is
:class:`umodel.control.imc.UModelIMC` with :class:`umodel.inversion.NewtonSolver`; every
function here names the reference method and equation it follows, in the same order of
floating-point operations wherever the reference's own order is known (it is not inside
BLAS/LAPACK calls, see :mod:`umodel.fast`).

State layout
------------
A controller lives in two 1-D arrays made by :mod:`umodel.fast.layout`:

``I`` (int64)
    configuration (sizes, estimator, remedy, ...), scalar state (``t``, flags) and the
    offsets of every block of ``S``; the indices are the ``I_*`` constants below.
``S`` (float64)
    scalar settings (``F_*`` constants), then the blocks: ``Theta``, RLS ``P``, the
    regressors, histories, limits, pre-drawn excitation levels, the outputs of the last
    step and a work area that the step carves into scratch vectors (no allocation, but
    for a small index array of the inverse's grid search).

A plant lives in ``PI`` / ``PS`` the same way (``Q_*`` indices).
"""

from __future__ import annotations

import math

import numpy as np

try:  # numba is a dependency; the import guard only keeps the error message readable
    from numba import njit as _njit, prange
except ImportError as exc:  # pragma: no cover
    raise ImportError("umodel.fast needs numba (pip install numba)") from exc


def njit(*args, **kwargs):
    """``numba.njit`` with NumPy's error model: a division by zero gives inf / nan (which
    the step checks for) instead of the test and branch that raising would need."""
    kwargs.setdefault("error_model", "numpy")
    return _njit(*args, **kwargs)

#: for kernels called only from other kernels: no CPython or C wrapper is generated
#: (each wrapper is code that every caller's module links in and LLVM optimises again;
#: about a sixth of a cold compile, measured with ``benchmarks/fast_path.py --cold``)
_INTERNAL = {"no_cpython_wrapper": True, "no_cfunc_wrapper": True}

__all__ = ["imc_step", "closed_loop", "closed_loop_batch", "plant_output", "plant_step",
           "newton_solve"]

# ------------------------------------------------------------ int header I
I_P, I_M, I_DEG, I_N0, I_N, I_NA, I_NB, I_NAH, I_NBH = 0, 1, 2, 3, 4, 5, 6, 7, 8
I_HAS_ARX, I_HAS_RBF, I_K, I_EST, I_REMEDY, I_MAXIT, I_RESTARTS = 9, 10, 11, 12, 13, 14, 15
I_NEXC, I_EXCHOLD, I_MEASURED, I_NLEV = 16, 17, 18, 19
# state
I_T, I_HAS_PHI, I_HAS_YH, I_DIVERGED, I_HAS_LINV, I_EXC_IDX, I_HAS_EXC = (20, 21, 22, 23,
                                                                          24, 25, 26)
# flags of the last step
I_UPDATED, I_EXCITING, I_SINGULAR, I_UNREACHABLE, I_AT_LIMIT, I_REJECTED = (27, 28, 29,
                                                                             30, 31, 32)
# offsets into S
(O_THETA, O_P, O_PHI, O_PHI0, O_YMN, O_DF, O_YLO, O_YHI, O_NOFF, O_NSCL, O_YH, O_UH,
 O_UPREV, O_LINV, O_LEV, O_EXCCUR, O_UMIN, O_UMAX, O_SPAN, O_CENT, O_OUT_U, O_OUT_YM,
 O_OUT_E, O_OUT_MU, O_OUT_YP, O_OUT_TG, O_WORK) = range(33, 60)
# appended later: restart cooldown and input probing (settings, then state)
I_RCOOL, I_COOLDOWN, I_PROBE_AFTER, I_STUCK = 60, 61, 62, 63
I_SIZE = 64

# estimator and remedy codes
EST_LMS, EST_NLMS, EST_EQ38, EST_EQ36, EST_RLS = 0, 1, 2, 3, 4
REM_PINV, REM_PREVIOUS, REM_REGULARIZE = 0, 1, 2

# -------------------------------------------------------- float header of S
F_LR, F_TRACE_CAP, F_TOL, F_REG, F_SCOND, F_MAXSTEP, F_ALPHA, F_RBFW, F_BAND = range(9)
F_OUT_ETA = 9
F_PROBE_AMP = 10
F_YSCALE = 11          # state: max |y| measured so far (UModelIMC._y_scale)
F_DIVF = 12            # umodel.control.imc.DIVERGENCE_FACTOR (set by the packing)
F_SIZE = 13

_YPRIME_FLOOR = 1e-6  # umodel.estimation.rates._YPRIME_FLOOR

# ------------------------------------------------------------- plant header
Q_KIND, Q_P, Q_M, Q_NA, Q_NB, Q_K, Q_DEG = 0, 1, 2, 3, 4, 5, 6
(Q_O_A, Q_O_B, Q_O_POLY, Q_O_C0, Q_O_C, Q_O_UMIN, Q_O_UMAX, Q_O_YPAST, Q_O_XH,
 Q_O_WORK) = range(7, 17)
Q_SIZE = 17
PLANT_HAMMERSTEIN, PLANT_UMODEL = 0, 1


# ================================================================ small helpers
@njit(cache=True, inline="always")
def _maxabs(v, k):
    """``np.max(np.abs(v[:k]))`` with NaN propagating as numpy does."""
    mx = abs(v[0])
    for i in range(1, k):
        a = abs(v[i])
        if a > mx or math.isnan(a):
            if not math.isnan(mx):
                mx = a
    return mx


@njit(cache=True, inline="always")
def _clip1(v, lo, hi):
    """``np.clip`` of one value (NaN passes through, as in numpy)."""
    if v < lo:
        v = lo
    if v > hi:
        v = hi
    return v


@njit(cache=True, inline="always")
def _all_finite(v, k):
    for i in range(k):
        if not math.isfinite(v[i]):
            return False
    return True


@njit(cache=True, inline="always")
def _pairwise_sum(v, k):
    """numpy's pairwise summation of ``v[:k]`` (``k <= 128``), as in ``np.sum``."""
    if k < 8:
        s = 0.0
        for i in range(k):
            s += v[i]
        return s
    r0, r1, r2, r3 = v[0], v[1], v[2], v[3]
    r4, r5, r6, r7 = v[4], v[5], v[6], v[7]
    i = 8
    while i < k - (k % 8):
        r0 += v[i]
        r1 += v[i + 1]
        r2 += v[i + 2]
        r3 += v[i + 3]
        r4 += v[i + 4]
        r5 += v[i + 5]
        r6 += v[i + 6]
        r7 += v[i + 7]
        i += 8
    s = ((r0 + r1) + (r2 + r3)) + ((r4 + r5) + (r6 + r7))
    while i < k:
        s += v[i]
        i += 1
    return s


# ============================================================= U-model pieces
# ================================================= small dense linear algebra
@njit(cache=True, **_INTERNAL)
def _svd(J, p, m, U, s, V):
    """One-sided Jacobi SVD of ``J`` (p x m, ``p >= m``): ``J = U diag(s) V'``.

    Accurate singular values to high relative accuracy (what ``np.linalg.cond`` needs
    near the singular threshold); ``U`` is p x m, ``V`` m x m. Columns of zero norm give
    a zero column of ``U``.
    """
    for r in range(p):
        for i in range(m):
            U[r, i] = J[r, i]
    for i in range(m):
        for k in range(m):
            V[i, k] = 1.0 if i == k else 0.0
    for _sweep in range(30):
        rotated = False
        for i in range(m - 1):
            for k in range(i + 1, m):
                a = 0.0
                b = 0.0
                g = 0.0
                for r in range(p):
                    a += U[r, i] * U[r, i]
                    b += U[r, k] * U[r, k]
                    g += U[r, i] * U[r, k]
                if g == 0.0 or abs(g) <= 2.220446049250313e-16 * math.sqrt(a * b):
                    continue
                rotated = True
                zeta = (b - a) / (2.0 * g)
                t = (1.0 if zeta >= 0 else -1.0) / (abs(zeta) + math.sqrt(1.0 + zeta * zeta))
                cs = 1.0 / math.sqrt(1.0 + t * t)
                sn = cs * t
                for r in range(p):
                    ui, uk = U[r, i], U[r, k]
                    U[r, i] = cs * ui - sn * uk
                    U[r, k] = sn * ui + cs * uk
                for r in range(m):
                    vi, vk = V[r, i], V[r, k]
                    V[r, i] = cs * vi - sn * vk
                    V[r, k] = sn * vi + cs * vk
        if not rotated:
            break
    for i in range(m):
        nrm = 0.0
        for r in range(p):
            nrm += U[r, i] * U[r, i]
        nrm = math.sqrt(nrm)
        s[i] = nrm
        if nrm > 0.0:
            for r in range(p):
                U[r, i] = U[r, i] / nrm


@njit(cache=True, **_INTERNAL)
def _svd_any(J, p, m, JT, U, s, V):
    """SVD of a p x m matrix of either shape; returns ``(k, transposed)``.

    For ``p < m`` the SVD of ``J'`` is taken (``J' = U s V'``, so ``J = V s U'``).
    """
    if p >= m:
        _svd(J, p, m, U, s, V)
        return m, False
    for r in range(p):
        for i in range(m):
            JT[i, r] = J[r, i]
    _svd(JT, m, p, U, s, V)
    return p, True


@njit(cache=True, inline="always")
def _svals_2x2(a, b, c, d):
    """``(s_max, s_min, True)`` of ``[[a, b], [c, d]]``: ``s_max`` from the two-angle
    formula, ``s_min = |det| / s_max`` (both to a few ulps of LAPACK's SVD)."""
    e, f, g, h = a + d, c - b, a - d, c + b
    s1 = math.sqrt(e * e + f * f)
    s2 = math.sqrt(g * g + h * h)
    smax = 0.5 * (s1 + s2)
    det = abs(a * d - b * c)
    if smax == 0.0:
        return 0.0, 0.0, True
    return smax, det / smax, True


@njit(cache=True, **_INTERNAL)
def _svals(J, p, m, JT, U, s, V):
    """Largest and smallest singular value of ``J`` (``np.linalg.svd(J)[[0, -1]]``).

    Returns ``(s_max, s_min, finite)``; ``finite`` is False for a ``J`` with a non-finite
    entry (numpy's SVD raises or gives NaN; the reference then counts it singular). 1 x 1
    and 2 x 2 in closed form (``s_max`` from the two-angle formula, ``s_min`` as
    ``|det| / s_max``, both to a few ulps of LAPACK's SVD), other shapes by
    :func:`_svd_any`.
    """
    for r in range(p):
        for i in range(m):
            if not math.isfinite(J[r, i]):
                return np.nan, np.nan, False
    if p == 1 and m == 1:
        a = abs(J[0, 0])
        return a, a, True
    if p == 2 and m == 2:
        return _svals_2x2(J[0, 0], J[0, 1], J[1, 0], J[1, 1])
    k, _ = _svd_any(J, p, m, JT, U, s, V)
    smax = s[0]
    smin = s[0]
    for i in range(1, k):
        if s[i] > smax:
            smax = s[i]
        if s[i] < smin:
            smin = s[i]
    return smax, smin, True


@njit(cache=True, **_INTERNAL)
def _pinv_apply(J, p, m, rcond, F, out, JT, U, s, V):
    """``out = pinv(J, rcond) @ F`` (``np.linalg.pinv``: ``s > rcond * max s`` kept)."""
    k, transposed = _svd_any(J, p, m, JT, U, s, V)
    smax = s[0]
    for i in range(1, k):
        if s[i] > smax:
            smax = s[i]
    cutoff = rcond * smax
    for i in range(m):
        out[i] = 0.0
    # J = Uj diag(s) Vj'  ->  pinv(J) F = Vj diag(1/s) Uj' F
    for q in range(k):
        if not s[q] > cutoff:
            continue
        proj = 0.0
        if not transposed:       # Uj = U (p x k), Vj = V (m x k)
            for r in range(p):
                proj += U[r, q] * F[r]
            proj = proj / s[q]
            for i in range(m):
                out[i] += V[i, q] * proj
        else:                    # J' = U s V'  ->  Uj = V (p x k), Vj = U (m x k)
            for r in range(p):
                proj += V[r, q] * F[r]
            proj = proj / s[q]
            for i in range(m):
                out[i] += U[i, q] * proj


@njit(cache=True, **_INTERNAL)
def _inverse(J, n, W, out):
    """``out = inv(J)`` (n x n) by Gauss-Jordan with partial pivoting; False if singular."""
    for r in range(n):
        for k in range(n):
            W[r, k] = J[r, k]
            out[r, k] = 1.0 if r == k else 0.0
    for col in range(n):
        piv = col
        big = abs(W[col, col])
        for r in range(col + 1, n):
            if abs(W[r, col]) > big:
                big = abs(W[r, col])
                piv = r
        if big == 0.0:
            return False
        if piv != col:
            for k in range(n):
                tmp = W[col, k]
                W[col, k] = W[piv, k]
                W[piv, k] = tmp
                tmp = out[col, k]
                out[col, k] = out[piv, k]
                out[piv, k] = tmp
        d = W[col, col]
        for k in range(n):
            W[col, k] = W[col, k] / d
            out[col, k] = out[col, k] / d
        for r in range(n):
            if r != col:
                f = W[r, col]
                if f != 0.0:
                    for k in range(n):
                        W[r, k] -= f * W[col, k]
                        out[r, k] -= f * out[col, k]
    return True


# ============================================================ Newton inverse
# The Newton kernels keep their scratch vectors in one work array ``W`` at fixed offsets
# (:func:`_w_offsets`) and index it directly: every array handed to a compiled call, and
# every view, costs a reference-count increment and decrement (atomic), which dominated
# an iteration when each helper took its vectors as separate arrays.
@njit(cache=True, inline="always")
def _w_offsets(q):
    """Offsets in ``W`` of ``u, F, Fn, un, step, start, s, rhs`` (``q`` each), of
    ``J, JT, U, V, G`` (``q * q`` each), then of ``c``, ``E`` (``q`` each) and the
    ``A_j`` (``deg p m``, ``A_j[r, i]`` at ``(j p + r) m + i``): ``10 q + 5 q^2 + deg p m``
    (then the grid search's blocks, :func:`newton_work_size`)."""
    return (0, q, 2 * q, 3 * q, 4 * q, 5 * q, 6 * q, 7 * q, 8 * q, 8 * q + q * q,
            8 * q + 2 * q * q, 8 * q + 3 * q * q, 8 * q + 4 * q * q, 8 * q + 5 * q * q,
            9 * q + 5 * q * q, 10 * q + 5 * q * q)


@njit(cache=True, inline="always")
def _w_model(q):
    """Offsets in ``W`` of the model a solve reads, ``c``, ``E`` and the ``A_j``: the
    last three blocks of :func:`_w_offsets` (the grid search's blocks follow the
    ``A_j``, ``deg p m`` long)."""
    o = _w_offsets(q)
    return o[13], o[14], o[15]


# The inverse's constants are copies of umodel.inversion.newton's, not imports: numba
# freezes a global into the compiled code, and its disk cache is keyed on this file alone,
# so an imported value changed in newton.py would keep being served stale from the cache.
# tests/test_fast.py checks that the copies equal the originals.

#: umodel.inversion.newton.BOOST_MIN, BOOST_FLOOR
_BOOST_MIN = 1e-3
_BOOST_FLOOR = 1e-7

#: umodel.inversion.newton.STALL
_STALL = 1e-6

#: umodel.inversion.newton.GRID_MAX_INPUTS, GRID_CANDIDATES, PROBE_ITER and grid_size
_GRID_MAX_INPUTS = 4
_GRID_CANDIDATES = 3
_PROBE_ITER = 3


@njit(cache=True, inline="always")
def _grid_size(m):
    """``umodel.inversion.newton.grid_size``: 33, 17, 7, 5 points per input for 1..4
    inputs."""
    if m == 1:
        return 33
    if m == 2:
        return 17
    if m == 3:
        return 7
    return 5


@njit(cache=True, inline="always")
def newton_work_size(p, m, deg):
    """Length of the work array of :func:`newton_solve`: the blocks of
    :func:`_w_offsets`, then the grid search's candidates (``m`` each), ``P``
    (``p m G``), points (``m G``), squared residuals (``G^m``), row minima
    (``G^(m-1)``) and powers of the points (``m G``), then the input of the leading
    probe (``q``, the last block).
    """
    q = max(p, m)
    n = _w_model(q)[2] + deg * p * m
    if m <= _GRID_MAX_INPUTS:
        G = _grid_size(m)
        K = 1
        for _ in range(m):
            K *= G
        n += _GRID_CANDIDATES * m + p * m * G + m * G + K + K // G + m * G
    return n + q


@njit(cache=True, inline="always")
def _row_min(R_row, G):
    """The least of ``R_row[:G]`` (``inf`` if none; a NaN is never the least)."""
    best = np.inf
    for g0 in range(G):
        if R_row[g0] < best:
            best = R_row[g0]
    return best


@njit(cache=True, inline="always")
def _grid_mark(R, RM, G, m, g):
    """Set the squared residuals ``R`` of the grid points within one index of ``g``
    (every input) to ``inf`` (``res[all(|gk - g| <= 1)] = inf`` of the reference), and
    recompute the minima ``RM`` of the grid rows (first input varying) that changed:
    the ``3^(m-1)`` neighbouring rows, three points each."""
    n = 1
    for _ in range(m - 1):
        n *= 3
    lo = g[0] - 1 if g[0] > 0 else 0
    hi = g[0] + 2 if g[0] + 2 < G else G
    for d in range(n):
        row = 0
        stride = 1
        dd = d
        inside = True
        for i in range(1, m):
            gi = g[i] + dd % 3 - 1
            dd //= 3
            if gi < 0 or gi >= G:
                inside = False
            row += gi * stride
            stride *= G
        if inside:
            R_row = R[row * G:(row + 1) * G]
            for g0 in range(lo, hi):
                R_row[g0] = np.inf
            RM[row] = _row_min(R_row, G)


@njit(cache=True)
def _grid_search(S, I, W, q, ocand, UA, oua, count):
    # count <= _GRID_CANDIDATES: newton_work_size reserves that many candidates
    """``umodel.inversion.newton.grid_search``: up to ``count`` grid points of least
    ``||F(u) - E||_2``, best first, each not within one grid index (on every input) of
    ``u = UA[oua:]`` or of a point picked before, into ``W[ocand + j m:]``; returns how
    many were found.

    ``F_r(u) = c_r + sum_i P_ri(u_i)`` is separable (Eq. 5): ``P`` is tabulated once per
    input and grid point, then the squared residuals of all points are computed row by
    row (a row: the first input varies; the same operations in the same order as the
    reference) with each row's minimum, and a pick scans the row minima and then one
    row, instead of all ``G^m`` points. The loops run over views of ``W`` (LLVM
    vectorises those; the same loops over offsets into ``W`` it does not).
    """
    p, m, deg = I[I_P], I[I_M], I[I_DEG]
    oumin, ospan = I[O_UMIN], I[O_SPAN]
    G = _grid_size(m)
    oc, oE, oA = _w_model(q)
    n_rows = 1                            # G^(m-1) rows of G points
    for i in range(1, m):
        n_rows *= G
    K = G * n_rows
    oP = ocand + count * m                # P[r, i, g] at (r m + i) G + g
    ox = oP + p * m * G                   # x[i, g] at i G + g
    ores = ox + m * G                     # squared residual of point k = sum g_i G^i
    ormin = ores + K                      # minimum of row k // G
    oxj = ormin + n_rows                  # x[i, g]^j
    P = W[oP:oP + p * m * G]
    X = W[ox:ox + m * G]
    R = W[ores:ores + K]
    RM = W[ormin:ormin + n_rows]
    XJ = W[oxj:oxj + m * G]
    for i in range(m):
        lo, span = S[oumin + i], S[ospan + i]
        for g in range(G):
            X[i * G + g] = lo + span * (g / (G - 1))
            XJ[i * G + g] = 1.0
    # P = sum_j A_j x^j, the powers by repeated products (the reference's order)
    for k in range(p * m * G):
        P[k] = 0.0
    for j in range(deg):
        for k in range(m * G):
            XJ[k] = XJ[k] * X[k]
        for r in range(p):
            for i in range(m):
                a = W[oA + (j * p + r) * m + i]
                P_ri = P[(r * m + i) * G:(r * m + i + 1) * G]
                XJ_i = XJ[i * G:(i + 1) * G]
                for g in range(G):
                    P_ri[g] = P_ri[g] + a * XJ_i[g]
    # Q[r, g] = c_r + P[r, 0, g] (the reference's first addition), over P[r, 0, :]
    for r in range(p):
        c = W[oc + r]
        Q = P[r * m * G:r * m * G + G]
        for g in range(G):
            Q[g] = c + Q[g]
    idx = np.zeros(m, np.int64)           # odometer over inputs 1 .. m-1, then a pick
    for row in range(n_rows):
        R_row = R[row * G:(row + 1) * G]
        for g0 in range(G):
            R_row[g0] = 0.0
        for r in range(p):
            base = r * m * G
            Q = P[base:base + G]
            e = W[oE + r]
            if m == 1:
                for g0 in range(G):
                    a = Q[g0] - e
                    R_row[g0] += a * a
            elif m == 2:                  # two inputs, the common case: one term
                v = P[base + G + idx[1]]
                for g0 in range(G):
                    a = (Q[g0] + v) - e
                    R_row[g0] += a * a
            else:
                for g0 in range(G):
                    t = Q[g0]
                    for i in range(1, m):
                        t = t + P[base + i * G + idx[i]]
                    a = t - e
                    R_row[g0] += a * a
        RM[row] = _row_min(R_row, G)
        for i in range(1, m):
            idx[i] += 1
            if idx[i] < G:
                break
            idx[i] = 0
    away = True                           # the grid index nearest to u_away, if finite
    for i in range(m):
        if not math.isfinite(UA[oua + i]):
            away = False
    if away:
        for i in range(m):
            idx[i] = int(math.floor((UA[oua + i] - S[oumin + i]) / S[ospan + i] * (G - 1)
                                    + 0.5))
        _grid_mark(R, RM, G, m, idx)
    found = 0
    for j in range(count):
        best_res = np.inf                 # the first row of least minimum, then its first
        best_row = 0                      # point of that residual: the first of equal
        for k in range(n_rows):           # residuals in the order of k, as np.argmin
            if RM[k] < best_res:
                best_res = RM[k]
                best_row = k
        if best_res == np.inf:
            break
        best_k = best_row * G
        while R[best_k] != best_res:
            best_k += 1
        for i in range(m):
            idx[i] = best_k % G
            best_k //= G
            W[ocand + j * m + i] = X[i * G + idx[i]]
        _grid_mark(R, RM, G, m, idx)
        found += 1
    return found


@njit(cache=True, inline="always")
def _eval_res(W, q, deg, p, m, ou, oF):
    """``W[oF:] = F(U) - E`` at ``U = W[ou:]``: ``UModel.evaluate`` (Eq. 5, repeated
    products for the powers) minus the target, ``c``, ``E``, ``A_j`` read from ``W``;
    returns ``||F(U) - E||_2`` (``newton._norm``: squares summed in order)."""
    oc, oE, oA = _w_model(q)
    for r in range(p):
        acc = W[oc + r]
        for j in range(deg):
            s = 0.0
            for i in range(m):
                ui = W[ou + i]
                uj = ui
                for _ in range(j):
                    uj = uj * ui
                s += W[oA + (j * p + r) * m + i] * uj
            acc += s
        W[oF + r] = acc - W[oE + r]
    s2 = W[oF] * W[oF]
    for r in range(1, p):
        s2 += W[oF + r] * W[oF + r]
    return math.sqrt(s2)


@njit(cache=True, inline="always")
def _jac_w(W, q, deg, p, m, ou, oJ):
    """``F'(U) = sum_j j A_j diag(U^{j-1})`` (Eq. 10, 37; ``UModel.jacobian``) into
    ``W[oJ:]`` (p x m, row-major) at ``U = W[ou:]``; returns
    ``||jacobian(|A|, |U|)||_F``, the size of the terms summed into ``F'(U)``
    (``NewtonSolver._newton``)."""
    oA = _w_model(q)[2]
    sq = 0.0
    for r in range(p):
        for i in range(m):
            acc = 0.0
            acc_abs = 0.0
            ui = W[ou + i]
            au = abs(ui)
            uj = 1.0                      # U^j by repeated products, as the reference
            vj = 1.0
            for j in range(deg):
                if j > 0:                 # (no power past the last: no spurious overflow)
                    uj = uj * ui
                    vj = vj * au
                t = W[oA + (j * p + r) * m + i]
                acc += ((j + 1) * t) * uj
                acc_abs += ((j + 1) * abs(t)) * vj
            W[oJ + r * m + i] = acc
            sq += acc_abs * acc_abs
    return math.sqrt(sq)


@njit(cache=True, inline="always")
def _lu_solve_w(W, oA, ob, ox, n):
    """Solve ``A x = b`` by LU with partial pivoting (as LAPACK gesv): ``A = W[oA:]``
    (n x n, row-major, overwritten), ``b = W[ob:]``, ``x`` into ``W[ox:]``; False if
    ``A`` is exactly singular."""
    for i in range(n):
        W[ox + i] = W[ob + i]
    for col in range(n):
        piv = col
        big = abs(W[oA + col * n + col])
        for r in range(col + 1, n):
            if abs(W[oA + r * n + col]) > big:
                big = abs(W[oA + r * n + col])
                piv = r
        if piv != col:
            for k in range(n):
                tmp = W[oA + col * n + k]
                W[oA + col * n + k] = W[oA + piv * n + k]
                W[oA + piv * n + k] = tmp
            tmp = W[ox + col]
            W[ox + col] = W[ox + piv]
            W[ox + piv] = tmp
        d = W[oA + col * n + col]
        if d == 0.0:
            return False
        inv = 1.0 / d
        for r in range(col + 1, n):
            f = W[oA + r * n + col] * inv
            W[oA + r * n + col] = f
            for k in range(col + 1, n):
                W[oA + r * n + k] -= f * W[oA + col * n + k]
            W[ox + r] -= f * W[ox + col]
    for i in range(n - 1, -1, -1):
        acc = W[ox + i]
        for k in range(i + 1, n):
            acc -= W[oA + i * n + k] * W[ox + k]
        W[ox + i] = acc / W[oA + i * n + i]
    return True


@njit(cache=True, inline="always")
def _svals_w(W, oJ, p, m, q):
    """:func:`_svals` of ``J = W[oJ:]`` (p x m): closed form for 1 x 1 and 2 x 2, else
    the Jacobi SVD on views of ``W``."""
    for k in range(p * m):
        if not math.isfinite(W[oJ + k]):
            return np.nan, np.nan, False
    if p == 1 and m == 1:
        a = abs(W[oJ])
        return a, a, True
    if p == 2 and m == 2:
        return _svals_2x2(W[oJ], W[oJ + 1], W[oJ + 2], W[oJ + 3])
    o = _w_offsets(q)
    return _svals(W[oJ:oJ + p * m].reshape((p, m)), p, m,
                  W[o[9]:o[9] + p * m].reshape((m, p)),
                  W[o[10]:o[10] + q * q].reshape((q, q)), W[o[6]:o[6] + q],
                  W[o[11]:o[11] + q * q].reshape((q, q)))


@njit(cache=True, inline="always")
def _newton_step(S, I, W, q, p, m, scale, boost):
    """Newton correction ``H`` (Eq. 11) with the singular remedy (``NewtonSolver._step``),
    from ``J``, ``F`` into ``step`` of ``W``.

    ``J`` is singular when its smallest singular value is at most
    ``max(s_max, scale) / singular_cond`` (``scale``: from :func:`_jac_w`); the pinv
    remedy cuts singular values at that same level.
    """
    _, oF, _, _, ostep, _, os, orhs, oJ, oJT, oU, oV, oG, _, _, _ = _w_offsets(q)
    smax, smin, finite = _svals_w(W, oJ, p, m, q)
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
                    g += W[oJ + r * m + i] * W[oJ + r * m + k]
                W[oG + i * m + k] = g
            acc = 0.0
            for r in range(p):
                acc += W[oJ + r * m + i] * W[oF + r]
            W[orhs + i] = acc
        for i in range(m):
            tr += W[oG + i * m + i]
        lam = S[F_REG] * max(tr / m, 1e-300)
        if singular:
            lam = max(lam, 1e-3 * tr / m, 1e-12)
        lam = max(lam, boost * tr / m)
        for i in range(m):
            W[oG + i * m + i] += lam
        ok = _lu_solve_w(W, oG, orhs, ostep, m)
        for i in range(m):
            W[ostep + i] = -W[ostep + i] if ok else np.nan
        return singular
    # the other remedies on views (each costs a little; the default is above)
    J = W[oJ:oJ + p * m].reshape((p, m))
    F = W[oF:oF + q]
    step = W[ostep:ostep + q]
    JT = W[oJT:oJT + p * m].reshape((m, p))
    U = W[oU:oU + q * q].reshape((q, q))
    V = W[oV:oV + q * q].reshape((q, q))
    s = W[os:os + q]
    if remedy == REM_PINV or p != m:
        _pinv_apply(J, p, m, rcond, F, step, JT, U, s, V)
        for i in range(m):
            step[i] = -step[i]
        return singular
    # "previous": invert J while it is well conditioned, else reuse the last inverse
    LINV = S[I[O_LINV]:I[O_LINV] + m * p].reshape((m, p))
    if not singular:
        if _inverse(J, m, W[oG:oG + m * m].reshape((m, m)), LINV):
            I[I_HAS_LINV] = 1
        else:  # the reference's np.linalg.inv would raise here; cond said regular
            singular = True
    if singular and I[I_HAS_LINV] == 0:
        _pinv_apply(J, p, m, rcond, F, step, JT, U, s, V)
        for i in range(m):
            step[i] = -step[i]
        return True
    for i in range(m):
        acc = 0.0
        for r in range(p):
            acc += LINV[i, r] * F[r]
        step[i] = -acc
    return singular


@njit(cache=True, **_INTERNAL)
def _newton(S, I, U0, ou0, W, q, scale, maxit):
    """Damped, projected Newton-Raphson from ``u0 = U0[ou0:]``, at most ``maxit``
    iterations (Eq. 8-12; ``NewtonSolver._newton``).

    Leaves the result in ``u`` of ``W`` and returns ``(residual, iterations, converged,
    singular)``.
    """
    p, m, deg = I[I_P], I[I_M], I[I_DEG]
    tol, max_step = S[F_TOL], S[F_MAXSTEP]
    ou, oF, oFn, oun, ostep, _, _, _, oJ, _, _, _, _, _, _, _ = _w_offsets(q)
    oumin, oumax, ospan = I[O_UMIN], I[O_UMAX], I[O_SPAN]
    for i in range(m):
        v = U0[ou0 + i]
        if v < S[oumin + i]:
            v = S[oumin + i]
        if v > S[oumax + i]:
            v = S[oumax + i]
        W[ou + i] = v
    res = _eval_res(W, q, deg, p, m, ou, oF)
    singular = False
    it = 0
    boost = 0.0
    while it < maxit and res > tol * scale:
        it += 1
        # J, and the size of the terms summed into it: J ~ 0 by cancellation is singular
        j_scale = _jac_w(W, q, deg, p, m, ou, oJ)
        if _newton_step(S, I, W, q, p, m, j_scale, boost):
            singular = True
        # trust region: no input moves more than max_step of its range
        big = abs(W[ostep]) / (max_step * S[ospan])
        for i in range(1, m):
            b = abs(W[ostep + i]) / (max_step * S[ospan + i])
            if b > big or math.isnan(b):
                if not math.isnan(big):
                    big = b
        if big > 1.0:
            for i in range(m):
                W[ostep + i] = W[ostep + i] / big
        # damping: halve until the residual does not grow
        alpha = 1.0
        res_new = np.nan
        for _ in range(8):
            for i in range(m):
                v = W[ou + i] + alpha * W[ostep + i]
                if v < S[oumin + i]:
                    v = S[oumin + i]
                if v > S[oumax + i]:
                    v = S[oumax + i]
                W[oun + i] = v
            res_new = _eval_res(W, q, deg, p, m, oun, oFn)
            if res_new <= res:
                break
            alpha *= 0.5
        # adaptive Levenberg-Marquardt lambda (NewtonSolver._newton)
        if alpha < 1.0:
            boost = max(10.0 * boost, _BOOST_MIN)
        else:
            boost = 0.1 * boost if boost > _BOOST_FLOOR else 0.0
        same = True
        for i in range(m):
            if W[oun + i] != W[ou + i]:
                same = False
        if res_new > res or same:
            break  # no descent left: closest point found (limit or local minimum)
        stalled = res - res_new <= _STALL * res
        for i in range(m):
            W[ou + i] = W[oun + i]
        for r in range(p):
            W[oF + r] = W[oFn + r]
        res = res_new
        if stalled:
            break  # a stationary point (an unreachable target's closest point)
    return res, it, res <= tol * scale, singular


@njit(cache=True, inline="always")
def _keep_better(W, ou, UO, ouo, m, res, conv, sing, best_res, best_conv, best_sing):
    """``NewtonSolver._better``: the result at ``u = W[ou:]`` replaces the best one (into
    ``UO[ouo:]``) if its residual is clearly lower; returns the best ``(residual,
    converged, singular)``."""
    if res < best_res * (1 - 1e-12):
        for i in range(m):
            UO[ouo + i] = W[ou + i]
        return res, conv, best_sing or sing
    return best_res, best_conv, best_sing


@njit(cache=True)
def newton_solve(S, I, c, theta, n0, target, u0, u_out, W):
    """``NewtonSolver.solve``: warm start, then (not converged) a global search over a
    grid of the limits and restarts from its ``_GRID_CANDIDATES`` best points in
    different basins (more than four inputs: from the centre and the centre moved along
    each axis); the best result is left in ``u_out``.

    Returns ``(residual, converged, singular)``. ``W`` is scratch of length
    :func:`newton_work_size` at least; ``c``, ``E`` and the ``A_j`` are copied into it
    once, so that the iterations index one array.
    """
    p, m, deg = I[I_P], I[I_M], I[I_DEG]
    q = max(p, m)
    oc, oE, oA = _w_model(q)
    for r in range(p):
        W[oc + r] = c[r]
        W[oE + r] = target[r]
        for j in range(deg):
            for i in range(m):
                W[oA + (j * p + r) * m + i] = theta[r, n0 + j * m + i]
    scale = 1.0 + _maxabs(target, p)
    return _solve(S, I, W, q, scale, u0, 0, u_out, 0)


@njit(cache=True, **_INTERNAL)
def _solve(S, I, W, q, scale, U0, ou0, UO, ouo):
    """:func:`newton_solve` once ``c``, ``E``, ``A_j`` are in ``W``: from
    ``u0 = U0[ou0:]``, the best input into ``UO[ouo:]``."""
    p, m, deg = I[I_P], I[I_M], I[I_DEG]
    ou, ostart = 0, _w_offsets(q)[5]
    ocand = _w_model(q)[2] + deg * p * m               # after c, E, A_j: the candidates
    oumin, oumax, ospan = I[O_UMIN], I[O_UMAX], I[O_SPAN]
    maxit = I[I_MAXIT]
    best_res, _, best_conv, best_sing = _newton(S, I, U0, ou0, W, q, scale, maxit)
    for i in range(m):
        UO[ouo + i] = W[ou + i]
    if best_conv or I[I_RESTARTS] == 0:
        return best_res, best_conv, best_sing
    if I[I_COOLDOWN] > 0:
        I[I_COOLDOWN] -= 1
        return best_res, best_conv, best_sing
    warm_res = best_res
    if m <= _GRID_MAX_INPUTS:
        # global search: the best grid points away from the warm start's result, in
        # different basins (NewtonSolver._restart_points)
        n_starts = _grid_search(S, I, W, q, ocand, UO, ouo, _GRID_CANDIDATES)
    else:
        n_starts = 1 + 2 * m
    # probes of _PROBE_ITER iterations; the one of least residual (the first of equal
    # ones, never a NaN) runs on to the cap (NewtonSolver.solve)
    probe_iter = min(_PROBE_ITER, maxit)
    olead = newton_work_size(p, m, deg) - q
    lead_res = np.inf
    lead_it = -1
    for k in range(n_starts):
        if m <= _GRID_MAX_INPUTS:
            for i in range(m):
                W[ostart + i] = W[ocand + k * m + i]
        else:
            for i in range(m):
                mid = 0.5 * (S[oumin + i] + S[oumax + i])
                quarter = 0.25 * S[ospan + i]
                if k == 0:
                    W[ostart + i] = mid
                else:
                    axis = (k - 1) // 2
                    sign = -1.0 if (k - 1) % 2 == 0 else 1.0
                    W[ostart + i] = mid + (sign if i == axis else 0.0) * quarter
        res, it, conv, sing = _newton(S, I, W, ostart, W, q, scale, probe_iter)
        best_res, best_conv, best_sing = _keep_better(W, ou, UO, ouo, m, res, conv, sing,
                                                      best_res, best_conv, best_sing)
        if best_conv:
            break
        if res < lead_res:
            lead_res, lead_it = res, it
            for i in range(m):
                W[olead + i] = W[ou + i]
    if (not best_conv and lead_it == probe_iter and maxit > probe_iter
            and lead_res <= best_res):
        res, _, conv, sing = _newton(S, I, W, olead, W, q, scale, maxit - probe_iter)
        best_res, best_conv, best_sing = _keep_better(W, ou, UO, ouo, m, res, conv, sing,
                                                      best_res, best_conv, best_sing)
    useful = best_conv or best_res < 0.99 * warm_res
    I[I_COOLDOWN] = 0 if useful else I[I_RCOOL]
    return best_res, best_conv, best_sing


# ============================================================ the IMC step
# The step indexes ``S`` at offsets (no reshapes), for the reason given above the Newton
# kernels, except in the RLS update, whose two n x n loops run over views of ``S``: LLVM
# vectorises a loop over a view and not the same loop over offsets into ``S``.
@njit(cache=True, inline="always")
def _features0_s(I, S, oyh, ouh, oout):
    """``phi_0`` (Eq. 14; ``UModel.features0``): ``[1, y lags, powers of U lags, RBF]``
    from ``y_hist = S[oyh:]`` (nah x p), ``u_hist = S[ouh:]`` (nbh x m), into
    ``S[oout:]``."""
    p, m, deg = I[I_P], I[I_M], I[I_DEG]
    k = oout
    if I[I_HAS_ARX]:
        S[k] = 1.0
        k += 1
        for lag in range(I[I_NA]):
            for i in range(p):
                S[k] = S[oyh + lag * p + i]
                k += 1
        for lag in range(I[I_NB]):
            for j in range(1, deg + 1):
                for i in range(m):
                    x = S[ouh + lag * m + i]
                    # U^j = U^(j-1) * U, the power m entries back (UModel._powers)
                    S[k] = x if j == 1 else S[k - m] * x
                    k += 1
    if I[I_HAS_RBF]:
        w = S[F_RBFW]
        onoff, onscl, ocent = I[O_NOFF], I[O_NSCL], I[O_CENT]
        for c in range(I[I_K]):
            d2 = 0.0
            for i in range(p):
                z = (S[oyh + i] - S[onoff + i]) / S[onscl + i]
                dz = z - S[ocent + c * p + i]
                d2 += dz * dz
            S[k] = math.exp(-d2 / (2.0 * w ** 2))
            k += 1


@njit(cache=True, inline="always")
def _regressor_s(S, ophi0, n0, deg, m, ou, ophi):
    """``phi = [phi_0; U; U^2; ...; U^M]`` (Eq. 15; ``UModel.regressor``) from
    ``phi_0 = S[ophi0:]``, ``U = S[ou:]``, into ``S[ophi:]``."""
    for k in range(n0):
        S[ophi + k] = S[ophi0 + k]
    k = ophi + n0
    for j in range(1, deg + 1):
        for i in range(m):
            x = S[ou + i]
            S[k] = x if j == 1 else S[k - m] * x                 # as _features0_s
            k += 1


@njit(cache=True, inline="always")
def _predict_s(S, oth, n, p, ophi, oout):
    """``S[oout:] = Theta phi`` (Eq. 16), ``Theta = S[oth:]`` (p x n), ``phi = S[ophi:]``."""
    for r in range(p):
        acc = 0.0
        base = oth + r * n
        for k in range(n):
            acc += S[base + k] * S[ophi + k]
        S[oout + r] = acc


@njit(cache=True, inline="always")
def _shift_hist(S, oyh, nah, p, ouh, nbh, m, ou):
    """Shift ``y_hist`` one lag (row 0 left to the caller) and push ``U = S[ou:]`` into
    ``u_hist`` (Eq. 14 data)."""
    for lag in range(nah - 1, 0, -1):
        for r in range(p):
            S[oyh + lag * p + r] = S[oyh + (lag - 1) * p + r]
    for lag in range(nbh - 1, 0, -1):
        for i in range(m):
            S[ouh + lag * m + i] = S[ouh + (lag - 1) * m + i]
    for i in range(m):
        S[ouh + i] = S[ou + i]


@njit(cache=True)
def imc_step(S, I, y, r_next):
    """One sample of :meth:`UModelIMC.step <umodel.control.imc.UModelIMC.step>`.

    Takes ``y(t)`` and ``r(t+1)``; leaves ``U(t)`` and the step's record (``y_m``, ``e``,
    ``mu``, ``eta``, ``|y'|``, ``E(t+1)``, flags) in the output blocks of ``S`` / ``I``.
    Returns 0, or 1 without touching the state when ``y`` or ``r_next`` does not have
    ``p`` entries.
    """
    p, m, deg, n0, n = I[I_P], I[I_M], I[I_DEG], I[I_N0], I[I_N]
    if y.shape[0] != p or r_next.shape[0] != p:
        return 1
    oth, ophi, ophi0, oup = I[O_THETA], I[O_PHI], I[O_PHI0], I[O_UPREV]
    oumin, oumax = I[O_UMIN], I[O_UMAX]
    ou, oym, oe, omu = I[O_OUT_U], I[O_OUT_YM], I[O_OUT_E], I[O_OUT_MU]
    oyp, otg, oymn, odf = I[O_OUT_YP], I[O_OUT_TG], I[O_YMN], I[O_DF]
    oyh, ouh, nah, nbh = I[O_YH], I[O_UH], I[I_NAH], I[I_NBH]
    ow = I[O_WORK]
    exciting = I[I_T] < I[I_NEXC]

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
    if not _all_finite(y, p):
        # a missing or non-finite reading: hold the input, leave the parameters alone;
        # the model advances one sample on its own prediction (UModelIMC._reject)
        I[I_REJECTED] = 1
        if I[I_HAS_PHI]:
            _shift_hist(S, oyh, nah, p, ouh, nbh, m, oup)
            for r in range(p):
                S[oyh + r] = S[oymn + r] + S[odf + r]
            _features0_s(I, S, oyh, ouh, ow)           # phi0 in the work area
            _regressor_s(S, ow, n0, deg, m, oup, ophi)
            _predict_s(S, oth, n, p, ophi, oymn)
            for k in range(n0):
                S[ophi0 + k] = S[ow + k]
        I[I_T] += 1
        for i in range(m):
            S[ou + i] = S[oup + i]
        return 0

    if exciting:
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
    # scratch in the work area: Theta candidate, P phi, J(U(t-1)), phi_0, c, E, U(t),
    # the RLS gain, then the Newton work array
    owth = ow
    opphi = owth + p * n
    ojy = opphi + n
    ofi0 = ojy + p * m
    oc = ofi0 + n0
    otarget = oc + p
    ounew = otarget + p
    ogain = ounew + m
    own = ogain + n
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
                                           max(abs(S[oyp + r]), _YPRIME_FLOOR))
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
                tr = _pairwise_sum(S[ogain:ogain + n], n)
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
    _shift_hist(S, oyh, nah, p, ouh, nbh, m, oup)
    for r in range(p):
        S[oyh + r] = y[r] if measured else S[oym + r] + S[odf + r]
    if I[I_HAS_YH] == 0:
        for lag in range(1, nah):
            for r in range(p):
                S[oyh + lag * p + r] = S[oyh + r]
        I[I_HAS_YH] = 1
    _features0_s(I, S, oyh, ouh, ofi0)

    # 3.-4. controller input and inverse (Eq. 7-12)
    for r in range(p):
        S[otarget + r] = r_next[r] - S[odf + r]
        S[otg + r] = S[otarget + r]
    if exciting:
        # random staircase of pre-drawn levels (UModelIMC._excitation)
        ocur = I[O_EXCCUR]
        if I[I_HAS_EXC] == 0 or I[I_T] % I[I_EXCHOLD] == 0:
            j = min(I[I_EXC_IDX], I[I_NLEV] - 1)
            olev = I[O_LEV] + j * m
            for i in range(m):
                S[ocur + i] = S[olev + i]
            I[I_EXC_IDX] += 1
            I[I_HAS_EXC] = 1
        for i in range(m):
            S[ounew + i] = S[ocur + i]
    else:
        for r in range(p):                               # c = Theta[:, :n0] phi_0
            acc = 0.0
            for k in range(n0):
                acc += S[oth + r * n + k] * S[ofi0 + k]
            S[oc + r] = acc
        q = max(p, m)
        W = S[own:]
        woc, woE, woA = _w_model(q)
        for r in range(p):
            W[woc + r] = S[oc + r]
            W[woE + r] = S[otarget + r]
            for j in range(deg):
                for i in range(m):
                    W[woA + (j * p + r) * m + i] = S[oth + r * n + n0 + j * m + i]
        mx = abs(S[otarget])
        for r in range(1, p):
            a = abs(S[otarget + r])
            if a > mx or math.isnan(a):
                if not math.isnan(mx):
                    mx = a
        _, conv, sing = _solve(S, I, W, q, 1.0 + mx, S, oup, S, ounew)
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
                S[ounew + i] = _clip1(S[ounew + i] + amp * span_i * sign, S[oumin + i],
                                      S[oumax + i])
    at_limit = 0
    for i in range(m):
        if S[ounew + i] <= S[oumin + i] or S[ounew + i] >= S[oumax + i]:
            at_limit = 1
    I[I_AT_LIMIT] = at_limit
    _regressor_s(S, ofi0, n0, deg, m, ounew, ophi)
    _predict_s(S, oth, n, p, ophi, oymn)                 # y_m(t+1) = Theta phi (Eq. 16)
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
    for i in range(m):
        S[oup + i] = S[ounew + i]
        S[ou + i] = S[ounew + i]
    I[I_HAS_PHI] = 1
    I[I_T] += 1
    return 0


# ================================================================== plants
# The plant kernels index ``PS`` at offsets too (a reshape calls a numba helper, about
# 40 ns, besides the reference counting of the view).
@njit(cache=True, **_INTERNAL)
def _plant_output_w(PS, PI, Y, oy):
    """``plant.output(state)`` into ``Y[oy:oy + p]``."""
    p, m, na = PI[Q_P], PI[Q_M], PI[Q_NA]
    oa, oyp = PI[Q_O_A], PI[Q_O_YPAST]
    if PI[Q_KIND] == PLANT_HAMMERSTEIN:
        nb, ob, oxh = PI[Q_NB], PI[Q_O_B], PI[Q_O_XH]
        for r in range(p):
            Y[oy + r] = 0.0
        for k in range(na):
            for r in range(p):
                acc = 0.0
                base = oa + (k * p + r) * p
                for q in range(p):
                    acc += PS[base + q] * PS[oyp + k * p + q]
                Y[oy + r] += acc
        for k in range(nb):
            for r in range(p):
                acc = 0.0
                base = ob + (k * p + r) * m
                for i in range(m):
                    acc += PS[base + i] * PS[oxh + k * m + i]
                Y[oy + r] += acc
    else:
        deg, oc0, oC, oup = PI[Q_DEG], PI[Q_O_C0], PI[Q_O_C], PI[Q_O_XH]
        for r in range(p):
            Y[oy + r] = PS[oc0 + r]
        for j in range(deg):
            for r in range(p):
                acc = 0.0
                base = oC + (j * p + r) * m
                for i in range(m):
                    uj = PS[oup + i]
                    for _ in range(j):
                        uj = uj * PS[oup + i]
                    acc += PS[base + i] * uj
                Y[oy + r] += acc
        for k in range(na):
            for r in range(p):
                acc = 0.0
                base = oa + (k * p + r) * p
                for q in range(p):
                    acc += PS[base + q] * PS[oyp + k * p + q]
                Y[oy + r] = Y[oy + r] + acc


@njit(cache=True)
def plant_output(PS, PI, y):
    """``plant.output(state)``: noise-free ``y°(t)`` (Hammerstein or U-model plant)."""
    _plant_output_w(PS, PI, y, 0)


@njit(cache=True)
def plant_step(PS, PI, u):
    """``plant.step(state, u)`` in place: apply ``u(t)`` (clipped) for one sample."""
    ow = PI[Q_O_WORK]
    _plant_output_w(PS, PI, PS, ow)                    # y(t) into the work area
    _plant_advance(PS, PI, u, PS, ow)


@njit(cache=True, inline="always")
def _plant_advance(PS, PI, u, Y, oy):
    """:func:`plant_step` given this sample's noise-free output ``y(t) = Y[oy:oy + p]``
    (the closed loop has it already: the plant's state has not moved since)."""
    p, m, na = PI[Q_P], PI[Q_M], PI[Q_NA]
    ow = PI[Q_O_WORK]
    oumin, oumax, oyp = PI[Q_O_UMIN], PI[Q_O_UMAX], PI[Q_O_YPAST]
    nah = max(na, 1)
    if PI[Q_KIND] == PLANT_HAMMERSTEIN:
        nb, K, opoly, oxh = PI[Q_NB], PI[Q_K], PI[Q_O_POLY], PI[Q_O_XH]
        if na:
            for k in range(na - 1, 0, -1):
                for r in range(p):
                    PS[oyp + k * p + r] = PS[oyp + (k - 1) * p + r]
            for r in range(p):
                PS[oyp + r] = Y[oy + r]
        for k in range(nb - 1, 0, -1):
            for i in range(m):
                PS[oxh + k * m + i] = PS[oxh + (k - 1) * m + i]
        ot = ow + p
        for i in range(m):
            v = _clip1(u[i], PS[oumin + i], PS[oumax + i])
            for k in range(K):
                # pow(v, 0) is 1 and pow(v, 1) is v exactly: no call for those two
                c = PS[opoly + i * K + k]
                PS[ot + k] = c if k == 0 else c * v if k == 1 else c * v ** float(k)
            x = _pairwise_sum(PS[ot:ot + K], K)         # HammersteinPlant.nonlinearity
            PS[oxh + i] = x
    else:
        for k in range(nah - 1, 0, -1):
            for r in range(p):
                PS[oyp + k * p + r] = PS[oyp + (k - 1) * p + r]
        for r in range(p):
            PS[oyp + r] = Y[oy + r]
        oup = PI[Q_O_XH]
        for i in range(m):
            PS[oup + i] = _clip1(u[i], PS[oumin + i], PS[oumax + i])


# ============================================================ closed loops
@njit(cache=True)
def closed_loop(step, S, I, PS, PI, ref, noise, steps, bound, record, Y0, Y, U, YM, E, MU,
                ETA, YP, FL, TH, PHI):
    """``umodel.simulation.simulate`` for a compiled plant and the compiled IMC.

    ``step`` is the controller step, :func:`imc_step` (or a specialised copy of it),
    passed as a first-class function (``numba.types.FunctionType``, the first type of
    ``umodel.fast.prepare.SIGNATURES["closed_loop"]``): the loop calls it through its address instead of linking its
    code in, so the step's machine code is compiled once, not again inside every loop
    (the larger part of a cold compile of the loop, ``benchmarks/fast_path.py --cold``).

    Fills the record arrays (one row per sample) and returns ``(n_done, diverged_at)``,
    ``diverged_at = -1`` when the run did not diverge. After the controller declares
    divergence it is out of the loop and the input is held to the end of the run; only
    a diverged plant output ends the run early. ``record``: also ``Theta`` and
    ``phi`` per sample (``TH``, ``PHI``).
    """
    p, m, n = I[I_P], I[I_M], I[I_N]
    y0 = np.empty(p)
    y = np.empty(p)
    out_u = S[I[O_OUT_U]:I[O_OUT_U] + m]
    oym, omu, oyp, otg = I[O_OUT_YM], I[O_OUT_MU], I[O_OUT_YP], I[O_OUT_TG]
    theta = S[I[O_THETA]:I[O_THETA] + p * n].reshape((p, n))
    phi = S[I[O_PHI]:I[O_PHI] + n]
    diverged_at = -1
    for t in range(steps):
        plant_output(PS, PI, y0)
        if (not _all_finite(y0, p)) or _maxabs(y0, p) > bound:
            return t, (t if diverged_at < 0 else diverged_at)
        for r in range(p):
            y[r] = y0[r] + noise[t, r]
            Y0[t, r] = y0[r]
            Y[t, r] = y[r]
        # after the controller declared divergence it is out of the loop and its input
        # held (umodel.simulation.simulate); its record stays NaN, its flags 0
        if diverged_at < 0:
            step(S, I, y, ref[t + 1])
            for r in range(p):
                YM[t, r] = S[oym + r]
                E[t, r] = S[otg + r]
                MU[t, r] = S[omu + r]
                YP[t, r] = S[oyp + r]
            ETA[t] = S[F_OUT_ETA]
            FL[t, 0] = I[I_EXCITING]
            FL[t, 1] = I[I_SINGULAR]
            FL[t, 2] = I[I_UNREACHABLE]
            FL[t, 3] = I[I_AT_LIMIT]
            FL[t, 4] = I[I_REJECTED]
            FL[t, 5] = I[I_UPDATED]
            if record:
                TH[t] = theta
                if I[I_HAS_PHI]:
                    PHI[t] = phi
            if I[I_DIVERGED]:
                diverged_at = t
        for i in range(m):
            U[t, i] = out_u[i]
        _plant_advance(PS, PI, out_u, y0, 0)
    return steps, diverged_at


@njit(cache=True, parallel=True)
def closed_loop_batch(step, S, I, PS, PI, ref, noise, steps, bound, Y0, Y, U, YM, E, MU,
                      ETA, YP, FL, n_done, diverged_at):
    """Many independent closed loops (one row of ``S``/``I``/``PS``/``PI`` each), in
    parallel over runs (``prange``); no parameter record."""
    R = S.shape[0]
    for k in prange(R):
        TH = np.empty((1, 1, 1))
        PHI = np.empty((1, 1))
        nd, da = closed_loop(step, S[k], I[k], PS[k], PI[k], ref[k], noise[k], steps,
                             bound[k], False, Y0[k], Y[k], U[k], YM[k], E[k], MU[k], ETA[k], YP[k],
                             FL[k], TH, PHI)
        n_done[k] = nd
        diverged_at[k] = da
