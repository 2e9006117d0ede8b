"""MIMO Hammerstein plants, and the paper's heat exchanger (Section 6.2).

A static polynomial per input feeds a linear MIMO ARX block (docs/contract.md section 1)::

    x_i(t) = sum_k c_ik u_i(t-1)^k
    y(t)   = sum_k a[k] y(t-1-k) + sum_k b[k] x(t-k)

``x(t)`` depends on ``u(t-1)`` (ERRATA item 1), so ``y(t)`` never depends on the input
being chosen at time ``t``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..errors import ParameterError
from ..numeric import dot
from .base import Plant, recursion_stable, recursion_steady_state

__all__ = ["HammersteinPlant", "heat_exchanger", "HEAT_EXCHANGER_POLY",
           "HEAT_EXCHANGER_LIMITS"]

#: ``x = -31.549u + 41.732u^2 + 24.201u^3 + 68.634u^4`` (paper Section 6.2; ERRATA 10)
HEAT_EXCHANGER_POLY = (0.0, -31.549, 41.732, 24.201, 68.634)
#: default actuator limits of the heat exchanger, see :func:`heat_exchanger`
HEAT_EXCHANGER_LIMITS = (0.0, 1.0)


@dataclass(frozen=True, eq=False)
class HammersteinPlant(Plant):
    """Generic MIMO Hammerstein plant."""

    poly: np.ndarray
    """(m, K+1) coefficients ``c_ik`` of each input's polynomial, constant first."""
    a: np.ndarray
    """(na, p, p) output coefficients ``a[k]`` of ``y(t-1-k)``."""
    b: np.ndarray
    """(nb, p, m) coefficients ``b[k]`` of ``x(t-k)``."""
    u_min: np.ndarray
    u_max: np.ndarray
    kind: str = "hammerstein"

    def __post_init__(self):
        object.__setattr__(self, "p", self.b.shape[1])
        object.__setattr__(self, "m", self.b.shape[2])

    # state = (y_past (na, p): y(t-1), y(t-2), ...;  x_now_past (nb, m): x(t), x(t-1), ...)
    def nonlinearity(self, u: np.ndarray) -> np.ndarray:
        """``x = N(u)``, elementwise polynomial of each input."""
        u = np.asarray(u, float)
        powers = u[:, None] ** np.arange(self.poly.shape[1])[None, :]
        return np.sum(self.poly * powers, axis=1)

    def initial_state(self):
        u0 = self.rest_input()
        y0 = self.steady_state(u0)
        x0 = self.nonlinearity(u0)
        return (np.tile(y0, (len(self.a), 1)), np.tile(x0, (len(self.b), 1)))

    def _y(self, y_past, x_hist):
        y = np.zeros(self.p)
        for k, ak in enumerate(self.a):
            y += dot(ak, y_past[k])
        for k, bk in enumerate(self.b):
            y += dot(bk, x_hist[k])
        return y

    def output(self, state):
        y_past, x_hist = state
        return self._y(y_past, x_hist)

    def step(self, state, u):
        y_past, x_hist = state
        y_now = self._y(y_past, x_hist)
        x_next = self.nonlinearity(self.clip(u))
        y_past = np.vstack([y_now[None, :], y_past[:-1]]) if len(self.a) else y_past
        x_hist = np.vstack([x_next[None, :], x_hist[:-1]])
        return (y_past, x_hist)

    def dc_gain(self) -> np.ndarray:
        """Steady-state gain ``(I - sum a)^{-1} sum b`` from ``x`` to ``y``."""
        return recursion_steady_state(self.a, self.b.sum(axis=0))

    def steady_state(self, u):
        return self.dc_gain() @ self.nonlinearity(self.clip(u))

    def is_stable(self) -> bool:
        """Spectral radius of the output recursion below 1."""
        return recursion_stable(self.a)

    @classmethod
    def from_arrays(cls, poly, a, b, u_min, u_max, kind="hammerstein"):
        """Build from nested lists, checking shapes.

        Raises
        ------
        ParameterError
            ``HammersteinPlant.b`` when ``b`` is not a non-empty list of ``p x m``
            matrices.
        """
        b = np.asarray(b, float)
        if b.ndim != 3 or b.shape[0] < 1:
            raise ParameterError("HammersteinPlant.b",
                                 "expected a non-empty list of p x m matrices")
        p, m = b.shape[1:]
        a = np.asarray(a, float).reshape(-1, p, p) if len(a) else np.zeros((0, p, p))
        poly = np.asarray(poly, float)
        return cls(poly=poly, a=a, b=b, u_min=np.asarray(u_min, float),
                   u_max=np.asarray(u_max, float), kind=kind)


def heat_exchanger(u_min=None, u_max=None, cubic: float = 24.201) -> HammersteinPlant:
    """The paper's 2x2 heat exchanger (Section 6.2).

    Static nonlinearity on both inputs
    ``x = -31.549u + 41.732u^2 + 24.201u^3 + 68.634u^4`` and linear block

    ``y1(t) = -0.82 y1(t-1) - 0.75 y1(t-2) + 0.81 x1(t) + 0.53 x2(t)``
    ``y2(t) = -0.61 y2(t-1) - 0.53 y2(t-2) + 0.62 x1(t) + 0.22 x2(t)``.

    Default limits ``0 <= u <= 1`` (normalised valve openings): they contain the
    minimum of the nonlinearity near ``u = 0.26`` (ERRATA item 10), so the inverse meets
    both branches and a zero derivative, as the paper's plant does. ``cubic`` is the
    coefficient of ``u^3`` (some sources quote ``-24.201``).
    """
    lo = HEAT_EXCHANGER_LIMITS[0] if u_min is None else u_min
    hi = HEAT_EXCHANGER_LIMITS[1] if u_max is None else u_max
    poly = list(HEAT_EXCHANGER_POLY)
    poly[3] = cubic
    return HammersteinPlant(
        poly=np.array([poly, poly], float),
        a=np.array([np.diag([-0.82, -0.61]), np.diag([-0.75, -0.53])]),
        b=np.array([[[0.81, 0.53], [0.62, 0.22]]]),
        u_min=np.broadcast_to(np.asarray(lo, float), (2,)).copy(),
        u_max=np.broadcast_to(np.asarray(hi, float), (2,)).copy(),
        kind="heat-exchanger",
    )
