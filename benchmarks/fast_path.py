"""Performance figures of the compiled fast path, written to a JSON file.

    PYTHONPATH=$PWD python benchmarks/fast_path.py [--out bench.json] [--threads 1 2]
    PYTHONPATH=$PWD python benchmarks/fast_path.py --cold

``--cold`` measures only the first use: ``umodel simulate examples/heat_exchanger.toml``
(the whole compiled loop), ``examples/heat_exchanger_pid.toml`` (the PID loop and its
tuning) and ``examples/robot_arm.toml`` (the compiled controller against the Python
arm), each in a fresh process with a new empty ``UMODEL_CACHE_DIR``, then again with
that cache filled, and the same command on ``--engine python`` for the cached start's
cost.

Runs :func:`umodel.perf.suite.run_bench` (the figures of ``umodel bench --json``) and a
batch-scaling table: aggregate steps/s of the heat-exchanger batch for each numba thread
count, so the parallel speed-up is a ratio measured in one run (the machine may be shared).
"""

from __future__ import annotations

import argparse
import json
import time

import numba

from umodel.perf.suite import _cfg, run_bench
from umodel.cli.common import to_jsonable
from umodel.engine import run_many


def batch_scaling(threads, size=16, steps=1500):
    cfgs = [_cfg(steps, seed) for seed in range(size)]
    run_many(cfgs[:2], "fast")  # compiled / cache loaded
    rows = []
    for n in threads:
        numba.set_num_threads(n)
        t0 = time.perf_counter()
        res = run_many(cfgs, "fast")
        sec = time.perf_counter() - t0
        rows.append({"threads": n, "batch_size": size, "steps": steps,
                     "steps_per_s": size * steps / sec, "kernel_s": res[0].seconds})
    numba.set_num_threads(numba.config.NUMBA_NUM_THREADS)
    return rows


def _timed(args, env):
    import os
    import subprocess
    import sys
    t0 = time.perf_counter()
    r = subprocess.run([sys.executable, "-m", "umodel", *args], env=env,
                       capture_output=True, text=True, timeout=3600)
    return time.perf_counter() - t0, r


def cold(examples=("heat_exchanger.toml", "heat_exchanger_pid.toml", "robot_arm.toml")):
    """Wall seconds of ``umodel simulate EXAMPLE --steps 200`` from an empty cache, from
    the filled cache, and on the Python engine (the difference: the cached start's
    cost, with the 200 samples' own run time)."""
    import os
    import tempfile
    from pathlib import Path
    root = Path(__file__).resolve().parent.parent
    rows = []
    for name in examples:
        with tempfile.TemporaryDirectory() as cache:
            env = {k: v for k, v in os.environ.items() if k != "NUMBA_CACHE_DIR"}
            env.update(UMODEL_CACHE_DIR=cache, PYTHONPATH=str(root))
            args = ["simulate", str(root / "examples" / name), "--steps", "200", "--json"]
            first, r1 = _timed(args, env)
            cached, r2 = _timed(args, env)
            python, r3 = _timed(args + ["--engine", "python"], env)
            rows.append({"example": name, "first_s": first, "cached_s": cached,
                         "python_engine_s": python,
                         "messages": r1.stderr.strip().splitlines(),
                         "ok": [r.returncode for r in (r1, r2, r3)]})
            print(json.dumps(rows[-1]), flush=True)
    return rows


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default="bench.json")
    ap.add_argument("--threads", type=int, nargs="+", default=[1, 2])
    ap.add_argument("--no-compile", action="store_true")
    ap.add_argument("--cold", action="store_true", help="only the first-use figures")
    args = ap.parse_args()
    if args.cold:
        cold()
        return
    out = run_bench(compile_cost=not args.no_compile)
    out["batch_scaling"] = batch_scaling([min(t, numba.config.NUMBA_NUM_THREADS)
                                          for t in args.threads])
    with open(args.out, "w") as fh:
        json.dump(to_jsonable(out), fh, indent=2)
    print(json.dumps(to_jsonable(out), indent=2))


if __name__ == "__main__":
    main()
