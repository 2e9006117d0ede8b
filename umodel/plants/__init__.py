"""Plants: the systems under control.

:class:`HammersteinPlant` (generic MIMO, and :func:`heat_exchanger`, paper Section 6.2),
:class:`UModelPlant` (a U-model with known parameters); a user's own:
:class:`FunctionPlant` (update and output functions), :func:`from_control`
(python-control systems), :class:`FMUPlant` (FMI 2.0 co-simulation FMUs, the
``umodel[fmu]`` extra). All follow :class:`Plant`.
"""

from .base import Plant, simulated_steady_state
from .function import FunctionPlant, from_control
from .hammerstein import HEAT_EXCHANGER_LIMITS, HammersteinPlant, heat_exchanger
from .umodel_plant import UModelPlant

__all__ = ["Plant", "HammersteinPlant", "heat_exchanger", "HEAT_EXCHANGER_LIMITS",
           "UModelPlant", "FunctionPlant", "from_control", "FMUPlant",
           "simulated_steady_state"]


def __getattr__(name):
    # FMUPlant needs FMPy (the umodel[fmu] extra): imported on first use only
    if name in ("FMUPlant", "FMUError"):
        from . import fmu
        return getattr(fmu, name)
    raise AttributeError(f"module 'umodel.plants' has no attribute {name!r}")
