"""Signals: references and measurement noise."""

from .noise import noise_std, white_noise
from .references import hold_levels, random_steps, reachable_steps, steps

__all__ = ["noise_std", "white_noise", "hold_levels", "random_steps", "reachable_steps",
           "steps"]
