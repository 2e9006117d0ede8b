"""A plant that is itself a U-model, with known true parameters (for the analysis).

    y(t) = c0 + sum_k a[k] y(t-1-k) + sum_j C_j u(t-1)^j            (docs/contract.md, Eq. 15)

The default controller for it uses the same structure (same degree, same output lags, a
constant in ``A_0``), so the true parameter matrix in the controller's layout is known and
``umodel analyze`` can measure the energies of Eq. 28 and Eq. 32 exactly.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..model.umodel import A0Spec, UModel
from .base import Plant, recursion_stable, recursion_steady_state

__all__ = ["UModelPlant"]


@dataclass(frozen=True, eq=False)
class UModelPlant(Plant):
    """U-model plant ``y(t) = c0 + sum a[k] y(t-1-k) + sum C_j u(t-1)^j``."""

    c0: np.ndarray
    """(p,) constant."""
    a: np.ndarray
    """(na, p, p) output coefficients."""
    coefficients: np.ndarray
    """(M, p, m) matrices ``C_1 ... C_M``."""
    u_min: np.ndarray
    u_max: np.ndarray
    kind: str = "umodel"

    def __post_init__(self):
        object.__setattr__(self, "p", self.coefficients.shape[1])
        object.__setattr__(self, "m", self.coefficients.shape[2])

    @property
    def degree(self) -> int:
        return self.coefficients.shape[0]

    def structure(self) -> UModel:
        """The U-model structure matching this plant (the default controller's model)."""
        return UModel(self.p, self.m, self.degree,
                      A0Spec(kind="arx", output_lags=len(self.a), input_lags=0))

    def true_theta(self, model: UModel | None = None) -> np.ndarray:
        """True parameters in the layout of ``model`` (default :meth:`structure`)."""
        model = model or self.structure()
        return model.theta_from_blocks(c0=self.c0, a=list(self.a),
                                       coefficients=list(self.coefficients))

    def _poly(self, u):
        return UModel.evaluate(self.c0, self.coefficients, u)

    def initial_state(self):
        y0 = self.steady_state(self.rest_input())
        return (np.tile(y0, (max(len(self.a), 1), 1)), self.rest_input())

    def output(self, state):
        y_past, u_prev = state
        y = self._poly(u_prev)
        for k, ak in enumerate(self.a):
            y = y + ak @ y_past[k]
        return y

    def step(self, state, u):
        y_now = self.output(state)
        y_past, _ = state
        y_past = np.vstack([y_now[None, :], y_past[:-1]])
        return (y_past, self.clip(u))

    def steady_state(self, u):
        return recursion_steady_state(self.a, self._poly(self.clip(u)))

    def is_stable(self) -> bool:
        """Spectral radius of the output recursion below 1."""
        return recursion_stable(self.a)
