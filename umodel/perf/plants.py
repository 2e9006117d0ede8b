"""What a user's plant costs per sample: ``plant.output`` plus ``plant.step``, the two calls
every driver makes, for each route a plant can take (``umodel bench``'s ``plants``).

``python_subclass``
    the quadruple tank of Johansson (2000) as a :class:`~umodel.Plant` subclass with 10
    RK4 steps per sample written in NumPy (``examples/fmu/twin.py``'s model);
``function_plant_ode``
    the same right-hand side as a continuous-time :class:`~umodel.plants.FunctionPlant`,
    sampled by SciPy's adaptive ``solve_ivp`` (zero-order hold);
``fmu`` / ``fmu_one_substep``
    the same model as an FMI 2.0 co-simulation FMU through FMPy, at ``dt = 5 s`` (10 RK4
    steps in C) and at ``dt = 0.5 s`` (1 step: nearly only the cost of FMI and FMPy),
    when the repository's ``examples/fmu`` can be built here (FMPy and a C compiler);
``heat_exchanger``
    a built-in plant on the same Python path, for scale.

Each figure is the best of ``repeats`` timings of ``steps`` samples, with the median.
"""

from __future__ import annotations

import importlib.util
import shutil
import statistics
import tempfile
import time
from pathlib import Path

import numpy as np

__all__ = ["time_plant", "plant_costs"]

_EXAMPLE = Path(__file__).resolve().parents[2] / "examples" / "fmu"

# Johansson (2000), Table I and setting P- of Table II
_AREA = np.array([28.0, 32.0, 28.0, 32.0])
_OUTLET = np.array([0.071, 0.057, 0.071, 0.057])
_PUMP = np.array([3.33, 3.35])
_GAMMA = np.array([0.70, 0.60])


def _tank_rhs(h, v):
    q = _OUTLET * np.sqrt(2 * 981.0 * np.maximum(h, 0.0))
    return np.array([(-q[0] + q[2] + _GAMMA[0] * _PUMP[0] * v[0]) / _AREA[0],
                     (-q[1] + q[3] + _GAMMA[1] * _PUMP[1] * v[1]) / _AREA[1],
                     (-q[2] + (1 - _GAMMA[1]) * _PUMP[1] * v[1]) / _AREA[2],
                     (-q[3] + (1 - _GAMMA[0]) * _PUMP[0] * v[0]) / _AREA[3]])


def time_plant(plant, steps: int, repeats: int, seed: int = 0) -> dict:
    """Microseconds per sample of ``output`` + ``step``: best and median of ``repeats``."""
    u = np.random.default_rng(seed).uniform(plant.u_min, plant.u_max, (steps, plant.m))
    runs = []
    for _ in range(repeats):
        state = plant.initial_state()
        try:
            t0 = time.perf_counter()
            for k in range(steps):
                plant.output(state)
                state = plant.step(state, u[k])
            runs.append((time.perf_counter() - t0) / steps * 1e6)
        finally:
            plant.release(state)
    return {"us_per_step": min(runs), "us_per_step_median": statistics.median(runs)}


def _subclass_tank(dt=5.0, substeps=10):
    from ..plants.base import Plant

    class QuadrupleTank(Plant):
        p, m = 2, 2
        u_min, u_max = np.zeros(2), np.full(2, 10.0)

        def initial_state(self):
            return np.array([12.4, 12.7, 1.8, 1.4])

        def output(self, h):
            return h[:2].copy()

        def step(self, h, v):
            k = dt / substeps
            for _ in range(substeps):
                k1 = _tank_rhs(h, v)
                k2 = _tank_rhs(h + 0.5 * k * k1, v)
                k3 = _tank_rhs(h + 0.5 * k * k2, v)
                k4 = _tank_rhs(h + k * k3, v)
                h = h + k / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
            return h
    QuadrupleTank.dt = dt
    return QuadrupleTank()


def _fmu_costs(steps, repeats) -> dict:
    try:
        import fmpy  # noqa: F401
    except ImportError:
        return {"skipped": "FMPy is not installed (pip install 'umodel[fmu]')"}
    if not (shutil.which("cc") or shutil.which("gcc")):
        return {"skipped": "no C compiler to build the example FMU"}
    if not (_EXAMPLE / "build_fmu.py").exists():
        return {"skipped": "the repository's examples/fmu is not here (an installed package)"}
    from ..plants.fmu import FMUPlant
    spec = importlib.util.spec_from_file_location("_umodel_build_fmu",
                                                  _EXAMPLE / "build_fmu.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    out = {}
    with tempfile.TemporaryDirectory() as tmp:
        path = mod.build_fmu(Path(tmp) / "tank.fmu")
        kw = dict(inputs=["v1", "v2"], outputs=["h1", "h2"], u_min=[0, 0], u_max=[10, 10])
        out["fmu"] = time_plant(FMUPlant(path, dt=5.0, **kw), steps, repeats)
        out["fmu_one_substep"] = time_plant(FMUPlant(path, dt=0.5, **kw), steps, repeats)
    return out


def plant_costs(steps: int = 1000, repeats: int = 3) -> dict:
    """The figures of the module documentation, as one dict."""
    from ..plants import FunctionPlant, heat_exchanger
    out = {"steps": steps, "repeats": repeats,
           "python_subclass": time_plant(_subclass_tank(), steps, repeats),
           "function_plant_ode": time_plant(
               FunctionPlant(lambda h, v: _tank_rhs(h, v), lambda h: h[:2],
                             x0=[12.4, 12.7, 1.8, 1.4], u_min=[0, 0], u_max=[10, 10],
                             dt=5.0, continuous=True), max(steps // 5, 20), repeats),
           "heat_exchanger": time_plant(heat_exchanger(), steps, repeats)}
    out.update(_fmu_costs(steps, repeats))
    return out
