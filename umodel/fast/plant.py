"""The plants of the compiled loop: Hammerstein (incl. the heat exchanger) and U-model.

``plant.output(state)`` and ``plant.step(state, u)`` of
:class:`~umodel.plants.HammersteinPlant` and :class:`~umodel.plants.UModelPlant` on a
packed plant ``(PS, PI)`` (:data:`umodel.fast.record.PLANT_BLOCKS`, packed by
:func:`umodel.fast.layout.pack_plant`). The kernels index ``PS`` at offsets (a reshape
calls a numba helper, about 40 ns, besides the reference counting of the view).
"""

from __future__ import annotations

from .jit import INTERNAL, clip1, njit, pairwise_sum
from .record import (PLANT_HAMMERSTEIN, Q_DEG, Q_K, Q_KIND, Q_M, Q_NA, Q_NB, Q_O_A, Q_O_B,
                     Q_O_C, Q_O_C0, Q_O_POLY, Q_O_UMAX, Q_O_UMIN, Q_O_WORK, Q_O_XH, Q_O_YPAST,
                     Q_P)

__all__ = ["plant_output", "plant_step", "plant_output_s", "plant_advance"]


@njit(cache=True, **INTERNAL)
def plant_output_s(PS, PI, Y, oy):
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
    plant_output_s(PS, PI, y, 0)


@njit(cache=True)
def plant_step(PS, PI, u):
    """``plant.step(state, u)`` in place: apply ``u(t)`` (clipped) for one sample."""
    ow = PI[Q_O_WORK]
    plant_output_s(PS, PI, PS, ow)                    # y(t) into the work area
    plant_advance(PS, PI, u, PS, ow)


@njit(cache=True, inline="always")
def plant_advance(PS, PI, u, Y, oy):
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
            v = clip1(u[i], PS[oumin + i], PS[oumax + i])
            for k in range(K):
                # pow(v, 0) is 1 and pow(v, 1) is v exactly: no call for those two
                c = PS[opoly + i * K + k]
                PS[ot + k] = c if k == 0 else c * v if k == 1 else c * v ** float(k)
            x = pairwise_sum(PS[ot:ot + K], K)         # HammersteinPlant.nonlinearity
            PS[oxh + i] = x
    else:
        for k in range(nah - 1, 0, -1):
            for r in range(p):
                PS[oyp + k * p + r] = PS[oyp + (k - 1) * p + r]
        for r in range(p):
            PS[oyp + r] = Y[oy + r]
        oup = PI[Q_O_XH]
        for i in range(m):
            PS[oup + i] = clip1(u[i], PS[oumin + i], PS[oumax + i])
