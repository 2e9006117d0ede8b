"""Controllers: the protocol every driver calls (:class:`Controller`), the adaptive
U-model IMC (paper Fig. 1) and a PID baseline."""

from .imc import DEFAULT_RATES, IMCConfig, StepInfo, UModelIMC
from .pid import PIDController, PIDGains
from .protocol import Controller

__all__ = ["Controller", "DEFAULT_RATES", "IMCConfig", "StepInfo", "UModelIMC",
           "PIDController", "PIDGains"]
