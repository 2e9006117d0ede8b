"""The heat exchanger (paper Section 6.2) over seeds: the figures the README quotes.

    python benchmarks/heat_exchanger_seeds.py [--seeds 20] [--steps 3000] [--variants default,paper,...]

Reachable-step references held 300 samples, 20 dB output noise, 3000 steps. For each
controller variant, one row per seed with ``relative_rmse`` of both outputs, then the
median and maximum. The variants go from the paper's own choices to the project's
default one change at a time, so that the table shows which change makes it work. The
runs take the compiled engine where it covers them (``umodel.engine.run``), the same
numbers as the Python reference's.
"""

from __future__ import annotations

import argparse
import copy
import json
import sys
import time
from concurrent.futures import ProcessPoolExecutor

import numpy as np

BASE = {"steps": 3000, "seed": 0,
        "plant": {"type": "heat-exchanger", "noise_snr_db": 20},
        "reference": {"type": "reachable-steps", "hold": 300}}

PAPER = {"type": "umodel-imc", "degree": 3, "a0": "rbf", "rbf_neurons": 2, "rbf_width": 1.0,
         "estimator": "lms", "learning_rate": 0.05, "feedback_filter": 1.0,
         "regressor_outputs": "measured", "supervisor": False}

VARIANTS = {
    "paper": PAPER,
    "paper-eq38": {**PAPER, "estimator": "eq38", "learning_rate": 0.95},
    "arx": {**PAPER, "a0": "arx"},
    "arx-nlms": {**PAPER, "a0": "arx", "estimator": "nlms", "learning_rate": 0.5},
    "arx-rls": {**PAPER, "a0": "arx", "estimator": "rls", "learning_rate": 0.999},
    "arx-rls-filter": {**PAPER, "a0": "arx", "estimator": "rls", "learning_rate": 0.999,
                       "feedback_filter": 0.1},
    "default": None,
    "probe": {"probe_after": 50},     # the default with input probing (README)
    "supervisor": {"supervisor": True},
    "no-supervisor": {"supervisor": False},
}


def one(args):
    name, seed, steps = args
    from umodel.config import parse_config
    from umodel.engine import run
    data = copy.deepcopy(BASE)
    data["seed"], data["steps"] = seed, steps
    if VARIANTS[name] is not None:
        data["controller"] = dict(VARIANTS[name])
    res = run(parse_config(data), record_parameters=False)
    return name, seed, res.summary()


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=20)
    ap.add_argument("--steps", type=int, default=3000)
    ap.add_argument("--variants", default="default")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--json", help="also write all rows to this JSON file")
    a = ap.parse_args(argv)
    names = a.variants.split(",")
    for n in names:
        if n not in VARIANTS:
            sys.exit(f"unknown variant {n!r}; choose from {', '.join(VARIANTS)}")
    jobs = [(n, s, a.steps) for n in names for s in range(a.seeds)]
    t0 = time.perf_counter()
    with ProcessPoolExecutor(a.workers) as ex:
        rows = list(ex.map(one, jobs))
    print(f"# heat exchanger, {a.seeds} seeds x {a.steps} steps, 20 dB, reachable steps "
          f"hold 300 ({time.perf_counter() - t0:.0f} s)\n")
    for n in names:
        rr = [r for r in rows if r[0] == n]
        print(f"## {n}: {json.dumps(VARIANTS[n]) if VARIANTS[n] else 'the default controller'}\n")
        sup = any("reexcitations" in m for _, _, m in rr)
        print("| seed | rel. RMSE y1 | rel. RMSE y2 | diverged | inputs on a limit |"
              + (" reexcitations |" if sup else ""))
        print("|---:|---:|---:|:---:|---:|" + ("---:|" if sup else ""))
        rel = []
        for _, s, m in rr:
            r = [np.nan if v is None else v for v in m["relative_rmse"]]
            rel.append(r)
            print(f"| {s} | {r[0]:.3f} | {r[1]:.3f} | {'yes' if m['diverged'] else 'no'} | "
                  f"{100 * (m['u_saturated_fraction'] or 0):.1f}% |"
                  + (f" {m['reexcitations']} |" if sup else ""))
        rel = np.array(rel)
        print(f"| **median** | {np.nanmedian(rel[:, 0]):.3f} | {np.nanmedian(rel[:, 1]):.3f} | "
              f"{sum(m['diverged'] for _, _, m in rr)} diverged | |")
        print(f"| **max** | {np.nanmax(rel[:, 0]):.3f} | {np.nanmax(rel[:, 1]):.3f} | | |\n")
    if a.json:
        with open(a.json, "w") as fh:
            json.dump([{"variant": n, "seed": s, **m} for n, s, m in rows], fh)


if __name__ == "__main__":
    main()
