"""The inverse's global search over a grid of the input limits (compiled).

``umodel.inversion.newton.grid_search`` on the blocks of a packed controller: the
model solved (``n_c``, ``n_e``, ``n_a``) and the grid's scratch (``g_*`` blocks of
:data:`umodel.fast.record.CONTROLLER_BLOCKS`).
"""

from __future__ import annotations

import math

import numpy as np

from .constants import GRID_CANDIDATES, grid_size
from .jit import njit
from .record import (O_G_CAND, O_G_P, O_G_RES, O_G_RMIN, O_G_X, O_G_XJ, O_N_A, O_N_C,
                     O_N_E, O_SPAN, O_U_NEW, O_UMIN)

__all__ = ["grid_search", "grid_search_s"]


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
def grid_search_s(S, I, p, m, deg, oua, count):
    # count <= GRID_CANDIDATES: the block g_cand holds that many candidates
    """``umodel.inversion.newton.grid_search``: up to ``count`` grid points of least
    ``||F(u) - E||_2``, best first, each not within one grid index (on every input) of
    ``u = S[oua:]`` or of a point picked before, into the block ``g_cand`` (``m`` each);
    returns how many were found. The model is the one in the blocks ``n_c``, ``n_e``,
    ``n_a`` (:func:`umodel.fast.newton.solve_s`).

    ``F_r(u) = c_r + sum_i P_ri(u_i)`` is separable (Eq. 5): ``P`` is tabulated once per
    input and grid point, then the squared residuals of all points are computed row by
    row (a row: the first input varies; the same operations in the same order as the
    reference) with each row's minimum, and a pick scans the row minima and then one
    row, instead of all ``G^m`` points. The loops run over views of ``S`` (LLVM
    vectorises those; the same loops over offsets into ``S`` it does not).
    """
    oumin, ospan = I[O_UMIN], I[O_SPAN]
    G = grid_size(m)
    oc, oE, oA = I[O_N_C], I[O_N_E], I[O_N_A]
    ocand = I[O_G_CAND]
    n_rows = 1                            # G^(m-1) rows of G points
    for i in range(1, m):
        n_rows *= G
    K = G * n_rows
    oP, ox, ores = I[O_G_P], I[O_G_X], I[O_G_RES]
    ormin, oxj = I[O_G_RMIN], I[O_G_XJ]
    P = S[oP:oP + p * m * G]              # P[r, i, g] at (r m + i) G + g
    X = S[ox:ox + m * G]                  # x[i, g] at i G + g
    R = S[ores:ores + K]                  # squared residual of point k = sum g_i G^i
    RM = S[ormin:ormin + n_rows]          # minimum of row k // G
    XJ = S[oxj:oxj + m * G]               # x[i, g]^j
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
                a = S[oA + (j * p + r) * m + i]
                P_ri = P[(r * m + i) * G:(r * m + i + 1) * G]
                XJ_i = XJ[i * G:(i + 1) * G]
                for g in range(G):
                    P_ri[g] = P_ri[g] + a * XJ_i[g]
    # Q[r, g] = c_r + P[r, 0, g] (the reference's first addition), over P[r, 0, :]
    for r in range(p):
        c = S[oc + r]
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
            e = S[oE + r]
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
        if not math.isfinite(S[oua + i]):
            away = False
    if away:
        for i in range(m):
            idx[i] = int(math.floor((S[oua + i] - S[oumin + i]) / S[ospan + i] * (G - 1)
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
            S[ocand + j * m + i] = X[i * G + idx[i]]
        _grid_mark(R, RM, G, m, idx)
        found += 1
    return found



@njit(cache=True)
def grid_search(S, I, c, A, target, u_away, count, out):
    """:func:`grid_search_s` of the model ``F(u) = c + sum_j A_j u^j`` (``A``: deg x p x
    m) for ``target``, away from ``u_away`` (NaN: from no point), on the limits and the
    scratch of the packed controller ``(S, I)``: up to ``count`` candidates into the rows
    of ``out``, best first; returns how many were found (``count <= GRID_CANDIDATES``)."""
    deg, p, m = A.shape
    oc, oE, oA, oua = I[O_N_C], I[O_N_E], I[O_N_A], I[O_U_NEW]
    for r in range(p):
        S[oc + r] = c[r]
        S[oE + r] = target[r]
        for j in range(deg):
            for i in range(m):
                S[oA + (j * p + r) * m + i] = A[j, r, i]
    for i in range(m):
        S[oua + i] = u_away[i]
    found = grid_search_s(S, I, p, m, deg, oua, min(count, GRID_CANDIDATES))
    ocand = I[O_G_CAND]
    for k in range(found):
        for i in range(m):
            out[k, i] = S[ocand + k * m + i]
    return found
