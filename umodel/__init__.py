"""umodel: adaptive U-model based internal model control of nonlinear MIMO plants.

Bring a plant, get its controller, close the loop::

    import umodel
    from umodel.plants import from_control          # or FunctionPlant, FMUPlant, a Plant
    plant = from_control(sys, u_min=[0, 0], u_max=[10, 10], dt=5.0)
    ctl = umodel.default_controller(plant, hold=300, seed=0)
    res = umodel.simulate(plant, ctl, reference)     # a SimulationResult
    res.metrics, res.save("run.mat"), res.to_control()

The public API by folder, in the order data flows through a loop:

``umodel.plants``      plants: :class:`Plant` (the protocol), Hammerstein and the paper's
                       heat exchanger, a U-model plant, the robot arm, and a user's own
                       (:class:`~umodel.plants.FunctionPlant`,
                       :func:`~umodel.plants.from_control`, :class:`~umodel.plants.FMUPlant`)
``umodel.signals``     references (steps, sines, recorded data) and measurement noise
``umodel.model``       the U-model: structure, regressor, output, Jacobian (Eq. 2-6, 14-16)
``umodel.estimation``  LMS and its learning-rate rules (Eq. 17, 25, 36-38), RLS
``umodel.inversion``   Newton-Raphson inverse with limits and remedies (Eq. 7-12)
``umodel.control``     the :class:`~umodel.control.Controller` protocol, the adaptive IMC
                       loop (Fig. 1) and a PID baseline
``umodel.simulation``  the closed-loop simulator, its result object, metrics and exporters
``umodel.analysis``    energy ratios, lossless map, small-gain bound (Eq. 28-38), figures
``umodel.config``      run configurations (TOML) checked at the edge
``umodel.cli``         the ``umodel`` command
"""

__version__ = "0.1.0"

#: the public names, each loaded on first use (PEP 562): ``import umodel`` itself costs
#: nothing, so the ``umodel`` command starts, and answers Ctrl-C, before numpy and numba
#: are loaded
_LAZY = {"build": ".config", "load_config": ".config", "parse_config": ".config",
         "run": (".config", "run_config"), "default_controller": ".config.controllers",
         "Controller": ".control", "IMCConfig": ".control", "UModelIMC": ".control",
         "A0Spec": ".model", "UModel": ".model", "Plant": ".plants",
         "SimulationResult": ".simulation", "simulate": ".simulation"}


#: the folders and modules reachable as attributes (``umodel.plants.FunctionPlant``)
_SUBPACKAGES = {"analysis", "cli", "config", "control", "engine", "errors", "estimation",
                "experiments", "fast", "inversion", "model", "numeric", "params", "perf",
                "plants", "realtime", "signals", "simulation", "sweep", "tuning"}


def __getattr__(name):
    import importlib
    if name in _SUBPACKAGES:
        return importlib.import_module("." + name, __name__)
    if name not in _LAZY:
        raise AttributeError(f"module 'umodel' has no attribute {name!r}")
    where = _LAZY[name]
    module, attr = where if isinstance(where, tuple) else (where, name)
    value = getattr(importlib.import_module(module, __name__), attr)
    globals()[name] = value
    return value


def __dir__():
    return sorted(set(globals()) | set(__all__) | _SUBPACKAGES)


__all__ = ["__version__", "Plant", "Controller", "default_controller", "simulate",
           "SimulationResult", "A0Spec", "UModel", "IMCConfig", "UModelIMC", "build",
           "load_config", "parse_config", "run", "signals"]
