"""The compiled controller's step with and without the live hand-over watch.

    python benchmarks/live_handover_step.py [--config examples/heat_exchanger.toml]

``FastIMC(live_handover=True)`` (the real-time loop's compiled controller) runs the
supervisor's hand-over test (S4-S6, umodel/control/supervisor.py) in Python around the
compiled step until it hands over. This drives the controller of ``--config`` against
its plant, sample by sample, both ways, and prints the step's p50 and p99 in
microseconds (the samples after the first 200; the plant's own step not included).
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent


def timings(cfg, live: bool) -> np.ndarray:
    from umodel.config.run import build
    from umodel.fast import FastIMC
    b = build(cfg)
    ctrl = FastIMC.from_reference(b.controller, info=False, live_handover=live)
    plant, r = b.plant, b.reference
    state, out = plant.initial_state(), []
    for t in range(cfg.steps):
        y = plant.output(state)
        t0 = time.perf_counter_ns()
        u, _ = ctrl.step(y, r[t + 1])
        out.append(time.perf_counter_ns() - t0)
        state = plant.step(state, u)
    return np.array(out[200:]) / 1e3


def main(argv=None) -> int:
    from umodel.config import load_config
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--config", default=str(HERE.parent / "examples" / "heat_exchanger.toml"))
    a = ap.parse_args(argv)
    cfg = load_config(a.config)
    timings(cfg, True)                               # kernels loaded, caches warm
    print("| step | p50 us | p99 us |")
    print("|---|---:|---:|")
    for live in (False, True):
        ts = timings(cfg, live)
        print(f"| {'live hand-over watch' if live else 'compiled step alone'} | "
              f"{np.median(ts):.1f} | {np.percentile(ts, 99):.1f} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
