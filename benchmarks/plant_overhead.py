"""Per-step cost of a plant: an FMU through FMPy against the same model in Python.

    PYTHONPATH=$PWD python benchmarks/plant_overhead.py [--steps 2000] [--repeats 5]

Builds the quadruple-tank FMU of ``examples/fmu/`` (a C compiler and FMPy are needed;
without them the JSON says why it was skipped) and times ``plant.output(state)`` plus
``plant.step(state, u)``, the two calls a driver makes per sample, on

- ``fmu``: :class:`umodel.plants.FMUPlant` at ``dt = 5 s`` (10 internal RK4 steps in C);
- ``fmu_one_substep``: the same FMU at ``dt = 0.5 s`` (1 internal step), which is almost
  only the cost of going through FMI and FMPy (``fmi2SetReal``, ``fmi2DoStep``,
  ``fmi2GetReal``);
- ``python_twin``: ``examples/fmu/twin.py``, the same model and integrator in Python
  (10 RK4 steps per sample).

Each figure is the best of ``repeats`` timings of ``steps`` samples (the least disturbed
by other load on the machine), with the median beside it. Prints one JSON object.
"""

from __future__ import annotations

import argparse
import importlib.util
import json
import platform
import shutil
import sys
import tempfile
from pathlib import Path


ROOT = Path(__file__).resolve().parents[1]
EXAMPLE = ROOT / "examples" / "fmu"

__all__ = ["plant_overhead"]


def _load(name: str):
    spec = importlib.util.spec_from_file_location(f"_umodel_example_{name}",
                                                  EXAMPLE / f"{name}.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def plant_overhead(steps: int = 2000, repeats: int = 5) -> dict:
    """The per-step figures of the module docstring, as a dict (the JSON printed)."""
    out = {"steps": steps, "repeats": repeats, "python": platform.python_version(),
           "machine": platform.machine()}
    try:
        import fmpy
    except ImportError:
        return {**out, "skipped": "FMPy is not installed (pip install 'umodel[fmu]')"}
    if not (shutil.which("cc") or shutil.which("gcc")):
        return {**out, "skipped": "no C compiler to build the FMU"}
    from umodel.perf.plants import time_plant
    from umodel.plants.fmu import FMUPlant

    out["fmpy"] = fmpy.__version__
    twin = _load("twin")
    with tempfile.TemporaryDirectory() as tmp:
        path = _load("build_fmu").build_fmu(Path(tmp) / "tank.fmu")
        kw = dict(inputs=["v1", "v2"], outputs=["h1", "h2"], u_min=[0, 0], u_max=[10, 10])
        out["fmu"] = time_plant(FMUPlant(path, dt=5.0, **kw), steps, repeats)
        out["fmu_one_substep"] = time_plant(FMUPlant(path, dt=0.5, **kw), steps, repeats)
    out["python_twin"] = time_plant(twin.QuadrupleTank(dt=5.0), steps, repeats)
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=2000)
    ap.add_argument("--repeats", type=int, default=5)
    args = ap.parse_args(argv)
    print(json.dumps(plant_overhead(args.steps, args.repeats), indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
