"""Controllers made for a plant: presets and tuned baselines, above both the plants and the
controllers (a plant knows no controller; a controller knows no plant).

:data:`CONTROLLER_PRESETS` and :data:`PID_TUNERS` map a plant's ``kind`` to the function
that makes its recommended U-model IMC settings or tunes its PID baseline.
"""

from __future__ import annotations

__all__ = ["CONTROLLER_PRESETS", "PID_TUNERS"]


# the arm's tuning module compiles (or loads) kernels of its own: it is imported when an
# arm asks for it, not by everything that imports the configuration
def _arm_controller(arm):
    from .arm import default_arm_controller
    return default_arm_controller(arm)


def _arm_pid(arm):
    from .arm import tune_arm_pid
    return tune_arm_pid(arm.no_load())


#: ``plant.kind`` -> ``f(plant) -> IMCConfig``: the recommended controller of that plant
CONTROLLER_PRESETS = {"robot-arm": _arm_controller}
#: ``plant.kind`` -> ``f(plant) -> PIDGains``: that plant's own PID tuner
PID_TUNERS = {"robot-arm": _arm_pid}
