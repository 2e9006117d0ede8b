"""The project's own benchmarks under a candidate default: does a layer that helps on the
literature plants cost anything on the heat exchanger or the random Hammerstein plants?

    python benchmarks/literature_regression.py --controller '{"supervisor": true}' \
        [--hx-seeds 20] [--rh-plants 30] [--rh-offset 5000]

Runs, one process, with the controller table given (a ``[controller]`` table as JSON;
``{}`` is the default controller):

* the heat exchanger of ``benchmarks/heat_exchanger_seeds.py`` (its ``BASE``: reachable
  steps held 300 samples, 20 dB, 3000 steps) on seeds ``0 .. hx-seeds-1``: max relative
  RMSE per seed, the median and the worst (the README's targets: median <= 0.04, worst
  <= 0.08);
* the random Hammerstein plants of ``benchmarks/random_hammerstein.py`` (its ``one``)
  at ``--rh-offset``: max relative RMSE per plant, with the minimum-phase ones'
  median and worst.

``umodel.config.run_config`` picks the engine (the compiled one where it covers the
configuration: the default; the Python reference for the optional layers).
"""

from __future__ import annotations

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
os.environ.setdefault("OMP_NUM_THREADS", "1")

import argparse                                          # noqa: E402
import copy                                              # noqa: E402
import json                                              # noqa: E402
import sys                                               # noqa: E402
import time                                              # noqa: E402
from pathlib import Path                                 # noqa: E402

import numpy as np                                       # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parent))


def heat_exchanger(controller: dict, seeds: int):
    from heat_exchanger_seeds import BASE
    from umodel.config import parse_config
    from umodel.engine import run
    out = []
    for seed in range(seeds):
        data = copy.deepcopy(BASE)
        data["seed"] = seed
        if controller:
            data["controller"] = dict(controller)
        t0 = time.perf_counter()
        s = run(parse_config(data), record_parameters=False).summary()
        worst = max(v for v in s["relative_rmse"] if v is not None)
        out.append(worst)
        print(f"hx seed {seed}: {worst:.4f} ({time.perf_counter() - t0:.1f} s)",
              file=sys.stderr, flush=True)
    return out


def random_plants(controller: dict, plants: int, offset: int):
    from random_hammerstein import minimum_phase, one
    rows = []
    for i in range(plants):
        t0 = time.perf_counter()
        index, plant, s = one((i, offset, 3000, controller or None, 300, 20.0))
        if s is None:
            continue
        worst = max(v for v in s["relative_rmse"] if v is not None)
        rows.append((index, minimum_phase(plant), worst))
        print(f"rh{offset}-{index}: {worst:.4f} ({time.perf_counter() - t0:.1f} s)",
              file=sys.stderr, flush=True)
    return rows


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--controller", default="{}")
    ap.add_argument("--hx-seeds", type=int, default=20)
    ap.add_argument("--rh-plants", type=int, default=30)
    ap.add_argument("--rh-offset", type=int, default=5000)
    ap.add_argument("--json", help="also write the numbers to this JSON file")
    a = ap.parse_args(argv)
    controller = json.loads(a.controller)
    hx = heat_exchanger(controller, a.hx_seeds) if a.hx_seeds else []
    rh = random_plants(controller, a.rh_plants, a.rh_offset) if a.rh_plants else []
    print(f"# controller {json.dumps(controller)}\n")
    if hx:
        print(f"heat exchanger, seeds 0-{len(hx) - 1}: median {np.median(hx):.4f}, "
              f"worst {max(hx):.4f}")
        print("per seed: " + ", ".join(f"{v:.4f}" for v in hx))
    if rh:
        mp = [w for _, ok, w in rh if ok]
        nmp = [(i, w) for i, ok, w in rh if not ok]
        print(f"random Hammerstein (offset {a.rh_offset}): minimum phase {len(mp)}, "
              f"median {np.median(mp):.4f}, worst {max(mp):.4f}, above 0.25: "
              f"{sum(w > 0.25 for w in mp)}")
        print("non-minimum phase: " + ", ".join(f"{i}: {w:.3f}" for i, w in nmp))
        print("per plant: " + ", ".join(f"{i}: {w:.4f}" for i, _, w in rh))
    if a.json:
        Path(a.json).write_text(json.dumps({"controller": controller, "hx": hx,
                                            "rh": rh}))


if __name__ == "__main__":
    main()
