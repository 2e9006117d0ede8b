"""umodel: adaptive U-model based internal model control of nonlinear MIMO plants.

The public API by folder, in the order data flows through a loop:

``umodel.plants``      plants (Hammerstein, the paper's heat exchanger, a U-model plant)
``umodel.signals``     references and measurement noise
``umodel.model``       the U-model: structure, regressor, output, Jacobian (Eq. 2-6, 14-16)
``umodel.estimation``  LMS and its learning-rate rules (Eq. 17, 25, 36-38), RLS
``umodel.inversion``   Newton-Raphson inverse with limits and remedies (Eq. 7-12)
``umodel.control``     the adaptive IMC loop (Fig. 1) and a PID baseline
``umodel.simulation``  the closed-loop simulator, its result object and metrics
``umodel.analysis``    energy ratios, lossless map, small-gain bound (Eq. 28-38), figures
``umodel.config``      run configurations (TOML) checked at the edge
``umodel.cli``         the ``umodel`` command
"""

__version__ = "0.1.0"

from .config import build, load_config, parse_config, run  # noqa: E402
from .control import IMCConfig, UModelIMC  # noqa: E402
from .model import A0Spec, UModel  # noqa: E402
from .simulation import SimulationResult, simulate  # noqa: E402

__all__ = ["__version__", "A0Spec", "UModel", "IMCConfig", "UModelIMC", "SimulationResult",
           "simulate", "build", "load_config", "parse_config", "run"]
