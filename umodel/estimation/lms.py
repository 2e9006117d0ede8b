"""The LMS-family update (paper Eq. 17), one for every learning-rate rule."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["LMSState", "lms_update"]


@dataclass(frozen=True)
class LMSState:
    """Parameters of an LMS-family estimator: ``theta``, p x n."""

    theta: np.ndarray


def lms_update(state: LMSState, phi: np.ndarray, error: np.ndarray, mu: np.ndarray) -> LMSState:
    """One LMS step, row by row: ``theta_i <- theta_i + mu_i e_i phi^T`` (Eq. 17).

    Parameters
    ----------
    state : LMSState
    phi : (n,) array
        The stacked regressor actually used for the prediction (ERRATA item 4).
    error : (p,) array
        A-priori error ``e(t) = y(t) - theta phi`` (ERRATA item 5).
    mu : (p,) array
        Learning rate of each output row, from a rate rule.

    Notes
    -----
    With ``theta~ = theta_true - theta`` this is ``theta~(t+1) = theta~(t) - mu e phi^T``
    (Eq. 21 with the sign of ERRATA item 6).
    """
    theta = state.theta + (np.asarray(mu) * np.asarray(error))[:, None] * phi[None, :]
    return LMSState(theta)
