"""Analysis: the paper's energy and small-gain quantities (Sections 4-5), and figures."""

from .energy import CONTRACTION_TOL, energy_analysis

__all__ = ["CONTRACTION_TOL", "energy_analysis"]
