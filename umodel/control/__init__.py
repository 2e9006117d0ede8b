"""Controllers: the adaptive U-model IMC (paper Fig. 1) and a PID baseline."""

from .imc import DEFAULT_RATES, IMCConfig, StepInfo, UModelIMC

__all__ = ["DEFAULT_RATES", "IMCConfig", "StepInfo", "UModelIMC"]
