"""Plants: the systems under control.

:class:`HammersteinPlant` (generic MIMO, and :func:`heat_exchanger`, paper Section 6.2),
:class:`UModelPlant` (a U-model with known parameters). All follow :class:`Plant`.
"""

from .base import Plant
from .hammerstein import HEAT_EXCHANGER_LIMITS, HammersteinPlant, heat_exchanger
from .umodel_plant import UModelPlant

__all__ = ["Plant", "HammersteinPlant", "heat_exchanger", "HEAT_EXCHANGER_LIMITS",
           "UModelPlant"]
