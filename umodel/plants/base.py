"""What every plant offers the simulator, the real-time loop and the sweeps.

A plant is a frozen description plus pure functions of an explicit state::

    state = plant.initial_state()
    y     = plant.output(state)        # y°(t), noise-free
    state = plant.step(state, u)       # apply u(t), held for one sample -> time t+1

By ERRATA item 1, ``u(t)`` first acts on ``y(t+1)``: ``output`` never depends on the
input being chosen, so there is no algebraic loop.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from typing import Any

import numpy as np

from ..errors import UnreachableError

__all__ = ["Plant", "recursion_stable", "recursion_steady_state"]


def recursion_stable(a: np.ndarray) -> bool:
    """Whether ``y(t) = sum_k a[k] y(t-1-k) + w`` is stable (companion spectral radius < 1).

    ``a`` is (na, p, p); no lags is stable.
    """
    a = np.asarray(a, float)
    if a.shape[0] == 0:
        return True
    na, p = a.shape[0], a.shape[1]
    comp = np.zeros((na * p, na * p))
    comp[:p, :] = np.hstack(list(a))
    comp[p:, :-p] = np.eye((na - 1) * p)
    return bool(np.max(np.abs(np.linalg.eigvals(comp))) < 1.0)


def recursion_steady_state(a: np.ndarray, w: np.ndarray) -> np.ndarray:
    """Steady state ``(I - sum_k a[k])^{-1} w`` of the output recursion (``w`` a vector or
    a matrix of columns); :class:`UnreachableError` if ``I - sum a`` is singular."""
    a = np.asarray(a, float)
    p = np.shape(w)[0]
    A = np.eye(p) - (a.sum(axis=0) if a.shape[0] else 0.0)
    try:
        return np.linalg.solve(A, w)
    except np.linalg.LinAlgError:
        raise UnreachableError("plant: I - sum(a) is singular, no steady state")


class Plant(ABC):
    """Abstract plant with ``p`` outputs, ``m`` inputs and actuator limits."""

    #: configuration name (``[plant] type``)
    kind: str = "plant"
    #: sample time in seconds (1.0 for plants defined in discrete time)
    dt: float = 1.0
    #: names and units of the signals, for logs and figures
    output_names: tuple[str, ...] = ()
    input_names: tuple[str, ...] = ()

    p: int
    m: int
    u_min: np.ndarray
    u_max: np.ndarray

    @abstractmethod
    def initial_state(self) -> Any:
        """State at time 0: the plant at rest under :meth:`rest_input`."""

    @abstractmethod
    def output(self, state) -> np.ndarray:
        """Noise-free output ``y°(t)`` of the state at time ``t``."""

    @abstractmethod
    def step(self, state, u: np.ndarray):
        """State at ``t+1`` after ``u(t)`` (clipped to the limits) acted for one sample."""

    @property
    def output_resolution(self) -> np.ndarray:
        """Quantisation step of each output reading (0 for exact outputs)."""
        return np.zeros(self.p)

    def rest_input(self) -> np.ndarray:
        """Input the plant rests at before the run: 0 where inside the limits, else mid-range."""
        mid = 0.5 * (self.u_min + self.u_max)
        return np.where((self.u_min <= 0) & (self.u_max >= 0), 0.0, mid)

    def clip(self, u) -> np.ndarray:
        return np.clip(np.asarray(u, float), self.u_min, self.u_max)

    def steady_state(self, u: np.ndarray) -> np.ndarray:
        """Output held at steady state by a constant input ``u``."""
        raise UnreachableError(f"{self.kind}: no steady-state map available")

    def reachable_levels(self, rng: np.random.Generator, n: int,
                         margin: float = 0.1) -> np.ndarray:
        """``n`` output levels that some input inside the limits holds at steady state.

        Inputs are drawn uniformly in the limits shrunk by ``margin`` of the range on each
        side, so that every level is reachable with room to spare (ERRATA item 11).
        """
        span = self.u_max - self.u_min
        lo, hi = self.u_min + margin * span, self.u_max - margin * span
        return np.array([self.steady_state(rng.uniform(lo, hi)) for _ in range(n)])

    def output_names_or_default(self) -> tuple[str, ...]:
        return self.output_names or tuple(f"y{i + 1}" for i in range(self.p))

    def input_names_or_default(self) -> tuple[str, ...]:
        return self.input_names or tuple(f"u{i + 1}" for i in range(self.m))
