"""Performance figures of the compiled fast path, written to a JSON file.

    PYTHONPATH=$PWD python benchmarks/fast_path.py [--out bench.json] [--threads 1 2]
    PYTHONPATH=$PWD python benchmarks/fast_path.py --cold
    PYTHONPATH=$PWD python benchmarks/fast_path.py --together 2
    PYTHONPATH=$PWD python benchmarks/fast_path.py --specialised-first-use
    PYTHONPATH=$PWD python benchmarks/fast_path.py --opt 3 2 1 0
    UMODEL_CACHE_DIR=$(mktemp -d) PYTHONPATH=$PWD python benchmarks/fast_path.py --llvm-split

``--cold`` measures only the first use: ``umodel simulate examples/heat_exchanger.toml``
(the whole compiled loop), ``examples/heat_exchanger_pid.toml`` (the PID loop and its
tuning) and ``examples/robot_arm.toml`` (the compiled controller against the Python
arm), each in a fresh process with a new empty ``UMODEL_CACHE_DIR``, then again with
that cache filled, and the same command on ``--engine python`` for the cached start's
cost.

``--together N`` starts ``N`` such first uses at once on one empty cache and reports the
wall seconds until the last one ends: with the compile lock one process compiles and the
others wait for it, then load.

``--specialised-first-use`` times the first use of the kernels specialised on the heat
exchanger's shape, in a fresh process on a new cache holding the generic kernels: with
the shape's inverse compiled by a helper process, then with ``UMODEL_COMPILE_HELPER=0``.

``--opt LEVEL...`` measures, for each numba optimisation level (``NUMBA_OPT``; ``default``:
not set, so umodel's :data:`umodel._jitcache.KERNEL_OPT`), the CPU
seconds (user + sys of the child process: a shared machine inflates wall time, not
this) of ``umodel simulate examples/heat_exchanger.toml`` from an empty cache and then
from the filled one, and the compiled step's cost at that level (:func:`step_cost`, in
a child process of its own): the closed loop's steps/s (best of five runs of the
example) and the median ``FastIMC.step`` from Python, replaying a compiled run's
measurements.

``--llvm-split`` runs ``umodel simulate examples/heat_exchanger.toml`` in a child process
with an empty cache, the whole compile in that process, and reports its CPU seconds and those spent in LLVM by numba's code
libraries (function passes, module passes, machine code), in all and for the five
libraries that cost most, and each umodel kernel's compile span from numba's compile
events (``kernels_s``, callees included): where a cold start goes.

Runs :func:`umodel.perf.suite.run_bench` (the figures of ``umodel bench --json``) and a
batch-scaling table: aggregate steps/s of the heat-exchanger batch for each numba thread
count, so the parallel speed-up is a ratio measured in one run (the machine may be shared).
"""

from __future__ import annotations

import argparse
import collections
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


def _fresh_env(cache, **extra) -> dict:
    """This environment for a child umodel of this repository on the kernel cache
    ``cache`` (numba's own cache folder setting dropped), with ``extra`` variables."""
    import os
    from pathlib import Path
    env = {k: v for k, v in os.environ.items() if k != "NUMBA_CACHE_DIR"}
    env.update(UMODEL_CACHE_DIR=cache, PYTHONPATH=str(Path(__file__).resolve().parent.parent),
               **extra)
    return env


def cold(examples=("heat_exchanger.toml", "heat_exchanger_pid.toml", "robot_arm.toml")):
    """Wall seconds of ``umodel simulate EXAMPLE --steps 200`` from an empty cache, from
    the filled cache, and on the Python engine (the difference: the cached start's
    cost, with the 200 samples' own run time)."""
    import tempfile
    from pathlib import Path
    root = Path(__file__).resolve().parent.parent
    rows = []
    for name in examples:
        with tempfile.TemporaryDirectory() as cache:
            env = _fresh_env(cache)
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


def together(n=2, example="heat_exchanger.toml"):
    """``n`` processes of ``umodel simulate EXAMPLE --steps 200`` started at once on one
    new empty cache (a sweep's workers, test processes): the wall seconds until the
    last one ends, and what each printed. With the compile lock
    (:func:`umodel.fast.prepare.compile_lock`) one compiles and the others wait and
    load."""
    import subprocess
    import sys
    import tempfile
    from pathlib import Path
    root = Path(__file__).resolve().parent.parent
    with tempfile.TemporaryDirectory() as cache:
        env = _fresh_env(cache)
        args = [sys.executable, "-m", "umodel", "simulate", str(root / "examples" / example),
                "--steps", "200", "--json"]
        t0 = time.perf_counter()
        procs = [subprocess.Popen(args, env=env, stdout=subprocess.PIPE,
                                  stderr=subprocess.PIPE, text=True) for _ in range(n)]
        outs = [p.communicate(timeout=3600) for p in procs]
        wall = time.perf_counter() - t0
    row = {"processes": n, "example": example, "wall_s": wall,
           "ok": [p.returncode for p in procs],
           "messages": [err.strip().splitlines() for _, err in outs],
           "same_results": len({json.dumps({k: v for k, v in json.loads(o).items()
                                            if k != "seconds"}, sort_keys=True)
                                for o, _ in outs}) == 1}
    print(json.dumps(row), flush=True)
    return row


_SPECIALISED_FIRST_USE = """
import json
from umodel import engine
from umodel.perf.suite import _cfg, _specialised_first_use
cfg = _cfg(200)
engine.run(cfg, "fast")                      # the generic kernels: not timed
engine.run_many([cfg, cfg.with_overrides(seed=1)], "fast")
seconds, kernel = _specialised_first_use()
print(json.dumps({"first_use_s": seconds, "kernel": kernel}))
"""


def specialised_first_use():
    """The first use of the kernels specialised on the heat exchanger's shape (the step,
    the closed loop and a batch, :func:`umodel.perf.suite._specialised_first_use`), in a
    fresh process on a new cache that holds the generic kernels: with the shape's
    inverse compiled in a helper process (two CPUs), then with
    ``UMODEL_COMPILE_HELPER=0`` (all in one process)."""
    import subprocess
    import sys
    import tempfile
    rows = []
    for helper in ("1", "0"):
        with tempfile.TemporaryDirectory() as cache:
            env = _fresh_env(cache, UMODEL_COMPILE_HELPER=helper)
            r = subprocess.run([sys.executable, "-c", _SPECIALISED_FIRST_USE], env=env,
                               capture_output=True, text=True, timeout=3600)
            row = {"helper": helper == "1", "ok": r.returncode}
            if r.returncode == 0:
                row.update(json.loads(r.stdout.strip().splitlines()[-1]))
            else:
                row["error"] = r.stderr.strip().splitlines()[-1:]
            rows.append(row)
            print(json.dumps(row), flush=True)
    return rows


def _cpu_run(args, env):
    """CPU seconds (user + sys) and wall seconds of one child process."""
    import resource
    import subprocess
    import sys
    r0 = resource.getrusage(resource.RUSAGE_CHILDREN)
    t0 = time.perf_counter()
    r = subprocess.run([sys.executable, *args], env=env, capture_output=True, text=True,
                       timeout=3600)
    wall = time.perf_counter() - t0
    r1 = resource.getrusage(resource.RUSAGE_CHILDREN)
    cpu = (r1.ru_utime - r0.ru_utime) + (r1.ru_stime - r0.ru_stime)
    return cpu, wall, r


def step_cost():
    """The compiled step at this process's ``NUMBA_OPT``: one JSON line on stdout."""
    import numpy as np
    from umodel import engine
    from umodel.config import load_config
    from umodel.fast import FastIMC
    cfg = load_config("examples/heat_exchanger.toml")
    rates, res = [], None
    for _ in range(5):
        b = engine.build(cfg, "fast")
        res = engine.simulate(b.plant, b.controller, b.reference, b.noise, cfg.steps,
                              b.warmup, False, "fast")
        rates.append(res.steps / res.seconds)
    b = engine.build(cfg, "fast")
    ctrl = FastIMC.from_reference(b.controller, info=False)
    ys = np.ascontiguousarray(res.measured)
    dts = []
    for t in range(len(ys)):
        t0 = time.perf_counter_ns()
        ctrl.step(ys[t], b.reference[t + 1])
        dts.append(time.perf_counter_ns() - t0)
    print(json.dumps({"closed_loop_steps_per_s": max(rates),
                      "step_us_p50": float(np.median(dts)) / 1e3,
                      "rmse": np.asarray(res.metrics["rmse"]).tolist()}))


def opt_levels(levels, example="heat_exchanger.toml"):
    """Cold and cached CPU seconds of ``umodel simulate`` and the step's cost, for each
    ``NUMBA_OPT`` level, measured back to back."""
    import os
    import subprocess
    import tempfile
    from pathlib import Path
    root = Path(__file__).resolve().parent.parent
    rows = []
    for level in levels:
        with tempfile.TemporaryDirectory() as cache:
            env = {k: v for k, v in os.environ.items()
                   if k not in ("NUMBA_CACHE_DIR", "NUMBA_OPT")}
            env.update(UMODEL_CACHE_DIR=cache, PYTHONPATH=str(root))
            if level != "default":       # else umodel's own level, umodel._jitcache
                env["NUMBA_OPT"] = str(level)
            args = ["-m", "umodel", "simulate", str(root / "examples" / example), "--json"]
            cold_cpu, cold_wall, r1 = _cpu_run(args, env)
            cached_cpu, cached_wall, r2 = _cpu_run(args, env)
            if example == "heat_exchanger.toml":      # the step measured on its run
                _, _, r3 = _cpu_run([str(Path(__file__).resolve()), "--step-cost"], env)
            else:
                r3 = subprocess.CompletedProcess([], 0, '{"step_cost": "not measured"}', "")
            cost = json.loads(r3.stdout.strip().splitlines()[-1]) if r3.returncode == 0 \
                else {"error": r3.stderr.strip()[-300:]}
            rows.append({"opt": level, "example": example, "cold_cpu_s": cold_cpu,
                         "cold_wall_s": cold_wall, "cached_cpu_s": cached_cpu,
                         "cached_wall_s": cached_wall, **cost,
                         "cannot_cache": "Cannot cache" in r2.stderr,
                         "ok": [r.returncode for r in (r1, r2, r3)]})
            print(json.dumps(rows[-1]), flush=True)
    return rows


def llvm_split(example="heat_exchanger.toml"):
    """In this process (call it with an empty cache): CPU seconds of ``umodel simulate
    EXAMPLE``, and of it, those in LLVM per numba code library; one JSON line. The whole
    compile runs here (``UMODEL_COMPILE_HELPER=0``: no second process for the inverse),
    so the figures are the CPU a cold start costs in all."""
    import contextlib
    import io
    import os
    os.environ["UMODEL_COMPILE_HELPER"] = "0"
    from numba.core import codegen
    spent = collections.defaultdict(collections.Counter)
    lib_class = codegen.JITCodeLibrary

    def timed(name, key):
        inner = getattr(lib_class, name)

        def wrapper(self, *a, **k):
            t0 = time.process_time()
            try:
                return inner(self, *a, **k)
            finally:
                spent[self.name.split(".")[-1]][key] += time.process_time() - t0
        setattr(lib_class, name, wrapper)
    timed("_optimize_functions", "function_passes")
    timed("_optimize_final_module", "module_passes")
    timed("_finalize_final_module", "machine_code")
    from numba.core import event
    from umodel.cli.main import main as cli
    t0 = time.process_time()
    with contextlib.redirect_stdout(io.StringIO()), \
            event.install_recorder("numba:compile") as compiles:
        cli(["simulate", f"examples/{example}", "--json"])
    total = time.process_time() - t0
    llvm = collections.Counter()
    for c in spent.values():
        llvm.update(c)
    top = sorted(spent.items(), key=lambda kv: -sum(kv[1].values()))[:5]
    print(json.dumps({"cpu_s": total, "llvm_s": dict(llvm),
                      "llvm_total_s": sum(llvm.values()),
                      "top_libraries_llvm_s": {k: sum(v.values()) for k, v in top},
                      "kernels_s": _kernel_spans(compiles.buffer)}))


def _kernel_spans(buffer, least=0.1):
    """Seconds from the start to the end of each kernel's compile, from numba's compile
    events: a span includes the kernels it calls (compiled while it is typed) and the
    code generation of the library it links. umodel's kernels only, largest first."""
    starts, spans = {}, collections.Counter()
    for ts, ev in buffer:
        disp = ev.data.get("dispatcher")
        func = getattr(disp, "py_func", None)
        if func is None or not func.__module__.startswith("umodel"):
            continue
        key = (id(disp), str(ev.data.get("args")))
        if ev.is_start:
            starts[key] = ts
        elif key in starts:
            spans[func.__qualname__] += ts - starts.pop(key)
    return {k: round(v, 2) for k, v in spans.most_common() if v >= least}


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default="bench.json")
    ap.add_argument("--threads", type=int, nargs="+", default=[1, 2])
    ap.add_argument("--no-compile", action="store_true")
    ap.add_argument("--cold", action="store_true", help="only the first-use figures")
    ap.add_argument("--specialised-first-use", action="store_true",
                    help="first use of the specialised kernels, with and without a helper")
    ap.add_argument("--together", type=int, metavar="N",
                    help="N first uses at once on one empty cache (the compile lock)")
    ap.add_argument("--opt", nargs="+", metavar="LEVEL", choices=["0", "1", "2", "3", "default"],
                    help="cold-start CPU seconds and step cost at these NUMBA_OPT levels")
    ap.add_argument("--example", default="heat_exchanger.toml",
                    help="the example of --opt (the step cost: heat_exchanger.toml only)")
    ap.add_argument("--step-cost", action="store_true", help=argparse.SUPPRESS)
    ap.add_argument("--llvm-split", action="store_true",
                    help="where a cold start's CPU seconds go (run with an empty cache)")
    args = ap.parse_args()
    if args.llvm_split:
        llvm_split()
        return
    if args.step_cost:
        step_cost()
        return
    if args.opt:
        opt_levels(args.opt, args.example)
        return
    if args.cold:
        cold()
        return
    if args.together:
        together(args.together)
        return
    if args.specialised_first_use:
        specialised_first_use()
        return
    out = run_bench(compile_cost=not args.no_compile)
    out["batch_scaling"] = batch_scaling([min(t, numba.config.NUMBA_NUM_THREADS)
                                          for t in args.threads])
    with open(args.out, "w") as fh:
        json.dump(to_jsonable(out), fh, indent=2)
    print(json.dumps(to_jsonable(out), indent=2))


if __name__ == "__main__":
    main()
