"""The U-model's pieces on the blocks of a packed controller (compiled).

``phi_0`` (Eq. 14), the regressor ``phi`` (Eq. 15), the prediction ``Theta phi``
(Eq. 16) and the shift of the histories, each on offsets into ``S``
(:mod:`umodel.fast.record`), in the reference's order of operations
(:class:`umodel.model.UModel`).
"""

from __future__ import annotations

import math

from .jit import njit
from .record import F_RBFW, I_HAS_ARX, I_HAS_RBF, I_K, I_NA, I_NB, O_CENT, O_NOFF, O_NSCL

__all__ = ["features0", "regressor", "predict", "shift_hist"]


@njit(cache=True, inline="always")
def features0(S, I, p, m, deg, oyh, ouh, oout):
    """``phi_0`` (Eq. 14; ``UModel.features0``): ``[1, y lags, powers of U lags, RBF]``
    from ``y_hist = S[oyh:]`` (nah x p), ``u_hist = S[ouh:]`` (nbh x m), into
    ``S[oout:]``."""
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
def regressor(S, ophi0, n0, deg, m, ou, ophi):
    """``phi = [phi_0; U; U^2; ...; U^M]`` (Eq. 15; ``UModel.regressor``) from
    ``phi_0 = S[ophi0:]``, ``U = S[ou:]``, into ``S[ophi:]``."""
    for k in range(n0):
        S[ophi + k] = S[ophi0 + k]
    k = ophi + n0
    for j in range(1, deg + 1):
        for i in range(m):
            x = S[ou + i]
            S[k] = x if j == 1 else S[k - m] * x                 # as features0
            k += 1


@njit(cache=True, inline="always")
def predict(S, oth, n, p, ophi, oout):
    """``S[oout:] = Theta phi`` (Eq. 16), ``Theta = S[oth:]`` (p x n), ``phi = S[ophi:]``."""
    for r in range(p):
        acc = 0.0
        base = oth + r * n
        for k in range(n):
            acc += S[base + k] * S[ophi + k]
        S[oout + r] = acc


@njit(cache=True, inline="always")
def shift_hist(S, oyh, nah, p, ouh, nbh, m, ou):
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

