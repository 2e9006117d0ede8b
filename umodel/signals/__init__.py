"""Signals: references and measurement noise."""

from .noise import noise_std, white_noise
from .references import (from_table, hold_levels, multisine, random_steps, reachable_steps,
                         sine, steps)

__all__ = ["noise_std", "white_noise", "hold_levels", "random_steps", "reachable_steps",
           "steps", "sine", "multisine", "from_table"]
