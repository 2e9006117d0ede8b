"""What a compiled step called from Python costs before it computes anything.

    PYTHONPATH=$PWD python benchmarks/step_floor.py [--rounds 3] [--steps 3000] [--json]

``umodel bench`` times ``FastIMC.step`` once per sample in a Python loop that measures
and steps the heat exchanger between two calls (``examples/heat_exchanger.toml``), and
padasip's NLMS update in the same loop. This script adds, in the same run and loop, an
empty kernel called exactly as ``FastIMC.step`` calls ``imc_step`` (both arguments
through ``np.ascontiguousarray``, the kernel's compiled entry point with the record,
the copy of the input it returns): the floor that any compiled step called from Python
pays, whatever it computes. Each figure also back to back (no plant between two calls:
a warm cache). Rounds are interleaved and the best median of each figure counts, as in
``umodel bench``.

The figures answer how much of a step's time is left for the controller's arithmetic
under a target given as a fraction of padasip's update: ``budget_us`` is that fraction
of padasip's update less the floor.
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np
from numba import njit

from umodel.config import build
from umodel.fast import FastIMC
from umodel.fast.api import _entry_point
from umodel.perf.suite import _cfg, _padasip_nlms

TARGET = 0.6        # the step's target: at most 0.6x padasip's update (docs/performance.md)


@njit(cache=False)
def _empty(S, I, y, r_next, solve):
    """Reads one number of each argument and returns: imc_step's signature, no work."""
    return S[0] + I[0] + y[0] + r_next[0] > 1e300


def _empty_step(steps):
    """A step with FastIMC.step's call path around :func:`_empty`."""
    c = FastIMC.from_reference(build(_cfg(steps)).controller, info=False)
    S, I, u = c._S, c._I, c._u
    kernel = _entry_point(_empty)
    asc, f64 = np.ascontiguousarray, np.float64

    def step(y, r_next):
        yv, rv = asc(y, f64), asc(r_next, f64)
        if yv.ndim != 1 or rv.ndim != 1 or kernel(S, I, yv, rv, 0):
            raise ValueError("shape")
        return u.copy(), None
    return step


def _controller(steps):
    return FastIMC.from_reference(build(_cfg(steps)).controller, info=False)


def _in_loop(step, steps, inputs=None):
    """p50 (us) of ``step(y, r)`` once per sample of the heat exchanger's run, the plant
    measured and stepped between two calls (with ``inputs``, else with the inputs the
    step returns); and the measurements ``y(t)`` and inputs of the run."""
    b = build(_cfg(steps))
    plant, state, ref, noise = b.plant, b.plant.initial_state(), b.reference, b.noise
    ts, ys, us = np.empty(steps), [], []
    clock = time.perf_counter_ns
    for t in range(steps):
        y = plant.output(state) + noise[t]
        r = ref[t + 1]
        t0 = clock()
        u, _ = step(y, r)
        ts[t] = clock() - t0
        u = u if inputs is None else inputs[t]
        ys.append(y)
        us.append(u)
        state = plant.step(state, u)
    return float(np.median(ts)) / 1e3, ys, us


def _back_to_back(step, ys):
    """p50 (us) of ``step(y(t), r(t+1))`` over the measurements ``ys`` of a run, with
    nothing between two calls: the same computation as in the loop, on a warm cache."""
    ref = build(_cfg(len(ys))).reference
    ts = np.empty(len(ys))
    clock = time.perf_counter_ns
    for t, y in enumerate(ys):
        r = ref[t + 1]
        t0 = clock()
        step(y, r)
        ts[t] = clock() - t0
    return float(np.median(ts)) / 1e3


def measure(steps=3000, rounds=3) -> dict:
    n_features = build(_cfg(10)).controller.model.n_features
    empty = _empty_step(steps)
    empty(np.zeros(2), np.zeros(2))                                    # compile
    _in_loop(_controller(50).step, 50)                                 # warm (cached)
    names = ("step", "empty", "padasip", "step_tight", "empty_tight", "padasip_tight")
    got = {k: [] for k in names}
    for _ in range(rounds):
        t_step, ys, us = _in_loop(_controller(steps).step, steps)
        got["step"].append(t_step)
        got["empty"].append(_in_loop(empty, steps, us)[0])
        got["padasip"].append(float(np.median(_padasip_nlms(n_features, us))))
        got["step_tight"].append(_back_to_back(_controller(steps).step, ys))
        got["empty_tight"].append(_back_to_back(empty, ys))
        got["padasip_tight"].append(float(np.median(_padasip_nlms(n_features))))
    out = {k + "_us_p50": min(v) for k, v in got.items()}
    out["rounds"] = got
    pa = out["padasip_us_p50"]
    out["target_over_padasip"] = TARGET
    out["step_over_padasip"] = out["step_us_p50"] / pa
    out["empty_over_padasip"] = out["empty_us_p50"] / pa
    out["step_work_us"] = out["step_us_p50"] - out["empty_us_p50"]
    out["budget_us"] = TARGET * pa - out["empty_us_p50"]
    return out


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=3000)
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--json", action="store_true")
    a = ap.parse_args(argv)
    out = measure(a.steps, a.rounds)
    if a.json:
        print(json.dumps(out, indent=1))
        return
    print(f"in the loop (plant between calls), p50 of {a.steps} samples, best of "
          f"{a.rounds} rounds:")
    print(f"  FastIMC.step                 {out['step_us_p50']:.2f} us "
          f"({out['step_over_padasip']:.2f}x padasip)")
    print(f"  empty kernel, same call path {out['empty_us_p50']:.2f} us "
          f"({out['empty_over_padasip']:.2f}x padasip)")
    print(f"  padasip NLMS update          {out['padasip_us_p50']:.2f} us")
    print(f"  the step's own work          {out['step_work_us']:.2f} us; left for it under "
          f"{TARGET}x padasip: {out['budget_us']:.2f} us")
    print(f"back to back (the same measurements, no plant between calls): FastIMC.step "
          f"{out['step_tight_us_p50']:.2f} us, empty "
          f"kernel {out['empty_tight_us_p50']:.2f} us, padasip "
          f"{out['padasip_tight_us_p50']:.2f} us")


if __name__ == "__main__":
    main()
