"""Products in one fixed order, shared by the reference code and the compiled kernels.

numpy's ``@`` and ``np.dot`` call BLAS, whose summation order and use of fused
multiply-add depend on the CPU and the library build. The compiled kernels
(:mod:`umodel.fast`) sum ``a[0] b[0] + a[1] b[1] + ...`` left to right, each product
rounded on its own (numba without fast-math emits no FMA). The reference code sums the
same way through :func:`dot`, so the two engines compute the same bits for the model's
and the plant's products. On a loop at its stability edge, which amplifies a last-bit
difference at every sample, this is what makes the engines agree on whether and when
a run diverges.
"""

from __future__ import annotations

import numpy as np

__all__ = ["dot", "solve"]


def dot(a, b) -> np.ndarray | float:
    """``sum_k a[..., k] * b[k]``, summed left to right, each product rounded alone.

    Parameters
    ----------
    a : (..., n) array
    b : (n,) array

    Returns
    -------
    float or (...,) array
        ``a @ b`` up to the order of the sum (``np.add.accumulate`` is sequential).

    Examples
    --------
    >>> dot([[1.0, 2.0], [3.0, 4.0]], [1.0, 1.0])
    array([3., 7.])
    >>> dot([0.1, 0.2, 0.3], [1.0, 1.0, 1.0]) == (0.1 + 0.2) + 0.3
    True
    """
    prod = np.multiply(a, b)
    if prod.shape[-1] == 0:
        out = np.zeros(prod.shape[:-1])
    else:
        out = np.cumsum(prod, axis=-1)[..., -1]
    return float(out) if out.ndim == 0 else out


def solve(A, b) -> np.ndarray:
    """``x`` with ``A x = b`` by LU with partial pivoting (LAPACK ``gesv``'s method), in
    the operation order of the compiled ``umodel.fast.linalg.lu_solve``; ``nan`` where ``A`` is exactly
    singular (the kernels' answer, where ``np.linalg.solve`` would raise).

    For the small systems of the Newton inverse (``m <= 4`` inputs) the loops cost
    less than a LAPACK call, and the two engines get the same bits.

    Examples
    --------
    >>> solve([[0.0, 2.0], [1.0, 1.0]], [2.0, 3.0])
    array([2., 1.])
    """
    A = np.array(A, float)
    x = np.array(b, float)
    n = x.size
    for col in range(n):
        piv = col + int(np.argmax(np.abs(A[col:, col])))   # the first of equal sizes
        if piv != col:
            A[[col, piv]] = A[[piv, col]]
            x[col], x[piv] = x[piv], x[col]
        d = A[col, col]
        if d == 0.0:
            return np.full(n, np.nan)
        inv = 1.0 / d
        for r in range(col + 1, n):
            f = A[r, col] * inv
            A[r, col + 1:] -= f * A[col, col + 1:]
            x[r] -= f * x[col]
    for i in range(n - 1, -1, -1):
        acc = x[i]
        for k in range(i + 1, n):
            acc -= A[i, k] * x[k]
        x[i] = acc / A[i, i]
    return x
