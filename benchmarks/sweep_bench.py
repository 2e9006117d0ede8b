"""Wall time of ``umodel sweep`` on heat-exchanger runs (a target of 1,000 runs of
3,000 steps in under 20 s on 2 cores, which needs the compiled fast path).

Measures whatever engine is available (``--engine auto``: :mod:`umodel.fast` if it can be
imported, else the pure-Python reference), end to end: checking every configuration,
starting the local Dask cluster, the runs, part files and the consolidated table.

    PYTHONPATH=$PWD python benchmarks/sweep_bench.py                 # 1000 x 3000, 2 workers
    PYTHONPATH=$PWD python benchmarks/sweep_bench.py --runs 40       # quick: extrapolated
    PYTHONPATH=$PWD python benchmarks/sweep_bench.py --json

With a smaller sweep the script also prints the time scaled linearly to 1,000 x 3,000
(start-up included, so an upper estimate).
"""

from __future__ import annotations

import argparse
import copy
import json
import sys
import tempfile
import time
import tomllib
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
TARGET_RUNS, TARGET_STEPS, TARGET_S = 1000, 3000, 20.0


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=TARGET_RUNS)
    ap.add_argument("--steps", type=int, default=TARGET_STEPS)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--engine", choices=("auto", "fast", "python"), default="auto")
    ap.add_argument("--batch-size", type=int, default=None)
    ap.add_argument("--json", action="store_true", help="print one JSON object")
    args = ap.parse_args(argv)

    from umodel.sweep import expand, parse_sweep
    from umodel.sweep.runner import resolve_engine, run_sweep

    base = tomllib.loads((ROOT / "examples" / "heat_exchanger.toml").read_text())
    base["steps"] = args.steps
    spec = parse_sweep({"base": copy.deepcopy(base), "grid": {"seed": list(range(args.runs))}})
    _, engine = resolve_engine(args.engine)

    t0 = time.perf_counter()
    runs = expand(spec)
    t_check = time.perf_counter() - t0
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / "bench.parquet"
        t1 = time.perf_counter()
        report = run_sweep(runs, out, workers=args.workers, batch_size=args.batch_size,
                           engine=args.engine, progress=not args.json)
        t_run = time.perf_counter() - t1
    wall = t_check + t_run
    # linear in the work, start-up included: an upper estimate for a smaller sweep
    projected = wall * (TARGET_RUNS * TARGET_STEPS) / (args.runs * args.steps)
    res = {"engine": engine, "runs": args.runs, "steps": args.steps, "workers": args.workers,
           "batches": report.batches, "check_s": round(t_check, 3), "wall_s": round(wall, 3),
           "runs_per_s": round(args.runs / wall, 2),
           "projected_1000x3000_s": round(projected, 1),
           "target_s": TARGET_S, "meets_target": bool(projected < TARGET_S),
           "diverged": report.diverged, "failed": report.failed}
    if args.json:
        print(json.dumps(res))
    else:
        print(f"engine {engine}: {args.runs} heat-exchanger runs x {args.steps} steps on "
              f"{args.workers} workers in {wall:.1f} s ({res['runs_per_s']} runs/s; "
              f"checks {t_check:.2f} s, {report.batches} Dask tasks)")
        print(f"projected for {TARGET_RUNS} x {TARGET_STEPS}: {projected:.1f} s "
              f"(target < {TARGET_S:g} s: {'met' if res['meets_target'] else 'not met'})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
