"""A discrete PID baseline, and the procedure that tunes it on a plant.

Per channel ``i`` (output ``i`` paired with virtual input ``i``)::

    e(t)   = r(t+1) - y(t)
    P      = kp e(t)
    I(t)   = I(t-1) + ki e(t)                  (frozen while the input saturates: anti-windup)
    D(t)   = a D(t-1) - kd (1 - a) (y(t) - y(t-1)),  a = 1 / (1 + N)    (filtered, on y)
    w(t)   = P + I + D
    u(t)   = clip(u_0 + K w(t), u_min, u_max)

``K`` is a static decoupler: the inverse of the plant's steady-state gain at ``u_0``
(identity for ``decouple = False``), so each channel of ``w`` sees a plant of unit
steady-state gain, and one set of gains is meaningful on any plant. Gains are per channel.

:func:`umodel.tuning.pid.tune_pid` is the project's reproducible tuning: the decoupler from finite
differences of the steady-state map, then ``(kp, ki, kd)`` minimising the ITAE of a
noise-free step-response run on the plant (Nelder-Mead on the logarithms of the gains).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ..errors import DimensionError, UModelError
from ..numeric import dot

__all__ = ["PIDGains", "PIDController", "steady_state_gain", "static_decoupler"]


@dataclass(frozen=True)
class PIDGains:
    """Gains of the decoupled PID, one value per channel."""

    kp: np.ndarray
    ki: np.ndarray
    kd: np.ndarray
    derivative_filter: float = 10.0
    """``N`` of the derivative filter (pole at ``1/(1+N)``)."""
    decoupler: np.ndarray | None = None
    """``K`` (m x p); None = identity."""
    u0: np.ndarray | None = None
    """Operating-point input; None = mid-range."""


@dataclass
class PIDController:
    """Discrete PID with derivative filter and anti-windup; ``step(y, r_next) -> (u, info)``."""

    gains: PIDGains
    u_min: np.ndarray
    u_max: np.ndarray
    _I: np.ndarray = field(init=False, repr=False)
    _D: np.ndarray = field(init=False, repr=False)
    _y_prev: np.ndarray | None = field(init=False, default=None, repr=False)

    def __post_init__(self):
        self.u_min = np.asarray(self.u_min, float)
        self.u_max = np.asarray(self.u_max, float)
        g = self.gains
        self.p = len(g.kp)
        self.m = len(self.u_min)
        self.K = np.eye(self.m, self.p) if g.decoupler is None else np.asarray(g.decoupler)
        if self.K.shape != (self.m, self.p):
            raise DimensionError(f"PID decoupler: expected {self.m}x{self.p}, got "
                                 f"{self.K.shape[0]}x{self.K.shape[1]}")
        self.u0 = (0.5 * (self.u_min + self.u_max) if g.u0 is None
                   else np.asarray(g.u0, float))
        self.reset()

    def reset(self) -> None:
        """Back to the state of construction: integral and derivative states at zero."""
        self._I = np.zeros(self.p)
        self._D = np.zeros(self.p)
        self._y_prev = None
        self.__dict__.pop("_u", None)
        self.diverged = False

    def step(self, y, r_next):
        """Take ``y(t)`` and ``r(t+1)``; return ``u(t)`` and ``None`` (no model to report)."""
        g = self.gains
        y = np.asarray(y, float)
        if not np.all(np.isfinite(y)):
            return self._last(), None
        e = np.asarray(r_next, float) - y
        a = 1.0 / (1.0 + g.derivative_filter)
        dy = np.zeros(self.p) if self._y_prev is None else y - self._y_prev
        # backward-Euler kd s / (1 + s/N) per sample: a unit ramp gives D -> -kd
        self._D = a * self._D - g.kd * (1 - a) * dy
        self._y_prev = y
        I_new = self._I + g.ki * e
        w = g.kp * e + I_new + self._D
        u_raw = self.u0 + dot(self.K, w)     # in the kernels' order (umodel.numeric)
        u = np.clip(u_raw, self.u_min, self.u_max)
        # anti-windup by conditional integration: keep the integral only while it does not
        # push an input further into its limit
        if np.any(u != u_raw):
            push = dot(self.K.T, u_raw - u)            # direction of the excess, per channel
            grow = np.sign(g.ki * e) == np.sign(push)
            I_new = np.where(grow & (push != 0), self._I, I_new)
            w = g.kp * e + I_new + self._D
            u = np.clip(self.u0 + dot(self.K, w), self.u_min, self.u_max)
        self._I = I_new
        self._u = u
        return u, None

    def _last(self):
        return getattr(self, "_u", self.u0.copy())


def steady_state_gain(plant, u0: np.ndarray, rel_step: float = 0.05) -> np.ndarray:
    """Finite-difference steady-state gain ``d y_ss / d u`` at ``u0`` (p x m)."""
    span = plant.u_max - plant.u_min
    G = np.zeros((plant.p, plant.m))
    for j in range(plant.m):
        h = rel_step * span[j]
        up, dn = u0.copy(), u0.copy()
        up[j] = min(u0[j] + h, plant.u_max[j])
        dn[j] = max(u0[j] - h, plant.u_min[j])
        G[:, j] = (plant.steady_state(up) - plant.steady_state(dn)) / (up[j] - dn[j])
    return G


def static_decoupler(plant, u0: np.ndarray) -> np.ndarray | None:
    """Inverse steady-state gain at ``u0``, or None where it is unavailable or singular."""
    try:
        G = steady_state_gain(plant, u0)
    except (UModelError, np.linalg.LinAlgError):
        return None
    if not np.all(np.isfinite(G)) or np.linalg.cond(G) > 1e8:
        return None
    return np.linalg.inv(G)
