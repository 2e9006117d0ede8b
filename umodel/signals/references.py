"""Reference signals ``r(t)``, the set point for ``y(t)`` (docs/contract.md section 1).

Each generator returns an array of shape ``(n, p)``.
"""

from __future__ import annotations

import numpy as np

from ..errors import ConfigError
from ..plants.base import Plant

__all__ = ["steps", "random_steps", "reachable_steps", "hold_levels"]


def hold_levels(levels: np.ndarray, hold: int, n: int) -> np.ndarray:
    """Each row of ``levels`` held ``hold`` samples, cycled to length ``n``."""
    levels = np.atleast_2d(np.asarray(levels, float))
    idx = (np.arange(n) // hold) % len(levels)
    return levels[idx]


def steps(levels, hold: int, n: int) -> np.ndarray:
    """Explicit levels, each held ``hold`` samples, repeated cyclically."""
    return hold_levels(levels, hold, n)


def random_steps(low, high, hold: int, n: int, rng: np.random.Generator) -> np.ndarray:
    """Levels drawn uniformly in ``[low, high]`` per output, a new one every ``hold``."""
    low, high = np.asarray(low, float), np.asarray(high, float)
    k = -(-n // hold)
    return hold_levels(rng.uniform(low, high, size=(k, low.size)), hold, n)


def reachable_steps(plant: Plant, hold: int, n: int, rng: np.random.Generator,
                    margin: float = 0.1) -> np.ndarray:
    """Levels that some input inside the limits holds at steady state (ERRATA item 11).

    A constant input is drawn uniformly inside the limits (shrunk by ``margin`` of the
    range at each end) for each hold, and its steady-state output is the level.
    """
    k = -(-n // hold)
    try:
        levels = plant.reachable_levels(rng, k, margin)
    except Exception as exc:  # noqa: BLE001 - any plant failure is a config problem here
        raise ConfigError("reference.type",
                          f"'reachable-steps' needs a plant with a steady state: {exc}")
    return hold_levels(levels, hold, n)
