"""Simulation: the closed loop, its result object and its metrics."""

from .closed_loop import DIVERGENCE_FACTOR, SimulationResult, simulate
from .metrics import tracking_metrics

__all__ = ["DIVERGENCE_FACTOR", "SimulationResult", "simulate", "tracking_metrics"]
