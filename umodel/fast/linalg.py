"""Small dense linear algebra of the inverse, on arrays the caller provides.

No allocation: every result and every scratch matrix is an argument. Singular values
by one-sided Jacobi (accurate to high relative accuracy, what ``np.linalg.cond`` needs
near the singular threshold), the pseudo-inverse (``np.linalg.pinv``), Gauss-Jordan
inversion and LU with partial pivoting (as LAPACK's ``gesv``) on a block of a flat
array (:func:`lu_solve`); and Cholesky (:func:`cholesky_solve`) for the symmetric
positive definite Gauss-Newton system of the receding horizon
(:mod:`umodel.fast.horizon`).
"""

from __future__ import annotations

import math

import numpy as np

from .jit import INTERNAL, njit

__all__ = ["svd", "svd_any", "svals_2x2", "svals", "pinv_apply", "inverse", "lu_solve",
           "cholesky_solve"]


@njit(cache=True, **INTERNAL)
def svd(J, p, m, U, s, V):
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


@njit(cache=True, **INTERNAL)
def svd_any(J, p, m, JT, U, s, V):
    """SVD of a p x m matrix of either shape; returns ``(k, transposed)``.

    For ``p < m`` the SVD of ``J'`` is taken (``J' = U s V'``, so ``J = V s U'``).
    """
    if p >= m:
        svd(J, p, m, U, s, V)
        return m, False
    for r in range(p):
        for i in range(m):
            JT[i, r] = J[r, i]
    svd(JT, m, p, U, s, V)
    return p, True


@njit(cache=True, inline="always")
def svals_2x2(a, b, c, d):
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


@njit(cache=True, **INTERNAL)
def svals(J, p, m, JT, U, s, V):
    """Largest and smallest singular value of ``J`` (``np.linalg.svd(J)[[0, -1]]``).

    Returns ``(s_max, s_min, finite)``; ``finite`` is False for a ``J`` with a non-finite
    entry (numpy's SVD raises or gives NaN; the reference then counts it singular). 1 x 1
    and 2 x 2 in closed form (``s_max`` from the two-angle formula, ``s_min`` as
    ``|det| / s_max``, both to a few ulps of LAPACK's SVD), other shapes by
    :func:`svd_any`.
    """
    for r in range(p):
        for i in range(m):
            if not math.isfinite(J[r, i]):
                return np.nan, np.nan, False
    if p == 1 and m == 1:
        a = abs(J[0, 0])
        return a, a, True
    if p == 2 and m == 2:
        return svals_2x2(J[0, 0], J[0, 1], J[1, 0], J[1, 1])
    k, _ = svd_any(J, p, m, JT, U, s, V)
    smax = s[0]
    smin = s[0]
    for i in range(1, k):
        if s[i] > smax:
            smax = s[i]
        if s[i] < smin:
            smin = s[i]
    return smax, smin, True


@njit(cache=True, **INTERNAL)
def pinv_apply(J, p, m, rcond, F, out, JT, U, s, V):
    """``out = pinv(J, rcond) @ F`` (``np.linalg.pinv``: ``s > rcond * max s`` kept)."""
    k, transposed = svd_any(J, p, m, JT, U, s, V)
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


@njit(cache=True, **INTERNAL)
def inverse(J, n, W, out):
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



@njit(cache=True, inline="always")
def lu_solve(W, oA, ob, ox, n):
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


@njit(cache=True, **INTERNAL)
def cholesky_solve(A, nf, rhs, out):
    """``out = A^-1 rhs`` for the symmetric ``A[:nf, :nf]`` (overwritten by its factor);
    False when it is not positive definite (where ``np.linalg.solve`` may raise)."""
    for j in range(nf):
        d = A[j, j]
        for k in range(j):
            d -= A[j, k] * A[j, k]
        if not d > 0.0:
            return False
        d = math.sqrt(d)
        A[j, j] = d
        for i in range(j + 1, nf):
            s = A[i, j]
            for k in range(j):
                s -= A[i, k] * A[j, k]
            A[i, j] = s / d
    for i in range(nf):
        s = rhs[i]
        for k in range(i):
            s -= A[i, k] * out[k]
        out[i] = s / A[i, i]
    for i in range(nf - 1, -1, -1):
        s = out[i]
        for k in range(i + 1, nf):
            s -= A[k, i] * out[k]
        out[i] = s / A[i, i]
    return True
