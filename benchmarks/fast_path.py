"""Performance figures of the compiled fast path, written to a JSON file.

    PYTHONPATH=$PWD python benchmarks/fast_path.py [--out bench.json] [--threads 1 2]

Runs :func:`umodel.cli.bench.run_bench` (the figures of ``umodel bench --json``) and a
batch-scaling table: aggregate steps/s of the heat-exchanger batch for each numba thread
count, so the parallel speed-up is a ratio measured in one run (the machine may be shared).
"""

from __future__ import annotations

import argparse
import json
import time

import numba

from umodel.cli.bench import _cfg, run_bench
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


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default="bench.json")
    ap.add_argument("--threads", type=int, nargs="+", default=[1, 2])
    ap.add_argument("--no-compile", action="store_true")
    args = ap.parse_args()
    out = run_bench(compile_cost=not args.no_compile)
    out["batch_scaling"] = batch_scaling([min(t, numba.config.NUMBA_NUM_THREADS)
                                          for t in args.threads])
    with open(args.out, "w") as fh:
        json.dump(to_jsonable(out), fh, indent=2)
    print(json.dumps(to_jsonable(out), indent=2))


if __name__ == "__main__":
    main()
