"""Recursive least squares with exponential forgetting, for the U-model's linear rows.

All output rows share the regressor, so they share one covariance ``P``. To keep ``P``
from blowing up while the loop sits at a set point (no excitation, forgetting < 1), its
trace is capped at its initial value: a standard anti-windup for RLS.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..numeric import dot

__all__ = ["RLSState", "rls_update"]


@dataclass(frozen=True)
class RLSState:
    """Parameters ``theta`` (p x n), covariance ``P`` (n x n), and its trace cap."""

    theta: np.ndarray
    P: np.ndarray
    trace_cap: float

    @classmethod
    def initial(cls, theta: np.ndarray, p0: float = 1e3) -> "RLSState":
        n = theta.shape[1]
        return cls(np.array(theta, float), p0 * np.eye(n), p0 * n)


def rls_update(state: RLSState, phi: np.ndarray, error: np.ndarray, lam: float) -> RLSState:
    """One RLS step with forgetting factor ``lam`` (``0 < lam <= 1``).

    ``k = P phi / (lam + phi' P phi)``, ``theta_i <- theta_i + e_i k'``,
    ``P <- (P - k phi' P) / lam``, then ``P`` is rescaled if its trace exceeds the cap.
    """
    P = state.P
    Pphi = dot(P, phi)                    # in the compiled kernels' order (umodel.numeric)
    denom = lam + dot(phi, Pphi)
    k = Pphi / denom
    theta = state.theta + np.outer(error, k)
    P = P - np.outer(k, Pphi)
    P = (P + P.T) * (0.5 / lam)           # symmetrised; one product, no division per entry
    tr = float(np.trace(P))
    if tr > state.trace_cap:
        P *= state.trace_cap / tr
    return RLSState(theta, P, state.trace_cap)
