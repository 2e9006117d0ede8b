"""Controllers made for a plant: presets and tuned baselines, above both the plants and the
controllers (a plant knows no controller; a controller knows no plant).

:data:`CONTROLLER_PRESETS` and :data:`PID_TUNERS` map a plant's ``kind`` to the function
that makes its recommended U-model IMC settings or tunes its PID baseline.
"""

from __future__ import annotations

from .arm import default_arm_controller, tune_arm_pid

__all__ = ["CONTROLLER_PRESETS", "PID_TUNERS"]

#: ``plant.kind`` -> ``f(plant) -> IMCConfig``: the recommended controller of that plant
CONTROLLER_PRESETS = {"robot-arm": default_arm_controller}
#: ``plant.kind`` -> ``f(plant) -> PIDGains``: that plant's own PID tuner
PID_TUNERS = {"robot-arm": lambda arm: tune_arm_pid(arm.no_load())}
