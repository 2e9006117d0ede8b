"""Per-sample time of the compiled controller step inside a compiled loop (no Python call).

    python benchmarks/kernel_profile.py [--config examples/heat_exchanger.toml] [--steps 3000]
        [--controller '{"estimator": "nlms", "learning_rate": 0.5}'] [--repeat 3]
        [--specialise]

The closed loop of ``umodel.fast.kernels.closed_loop`` with a clock read around each
``imc_step`` (``clock_gettime(CLOCK_MONOTONIC)`` through ctypes, about 20 ns a read), so
that the figures are the kernel's own: excitation samples, samples whose target was
reached, and samples whose target was out of reach (warm start, grid search, probes).
``umodel bench`` times the same step called from Python, which adds the call (about
0.4 us) and a colder cache. Linux only (the clock comes from libc). Prints the best of
``--repeat`` runs of each figure, since the machine may be shared. ``--specialise``: the
kernels specialised on the model's shape (:mod:`umodel.fast.specialise`).
"""

from __future__ import annotations

import argparse
import ctypes
import ctypes.util
import json
import sys

import numpy as np
from numba import njit

from umodel.config import build, parse_config
from umodel.config.run import read_toml
from umodel.errors import UModelError
from umodel.fast import FastIMC
from umodel.fast import plant as PL
from umodel.fast import record as R
from umodel.fast.layout import pack_plant

_libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6")
_clock_gettime = _libc.clock_gettime
_clock_gettime.argtypes = [ctypes.c_int, ctypes.c_void_p]
_clock_gettime.restype = ctypes.c_int
_CLOCK_MONOTONIC = 1


@njit
def _now(buf):
    _clock_gettime(_CLOCK_MONOTONIC, buf.ctypes.data)
    return buf[0] * 1_000_000_000 + buf[1]


_LOOP_SRC = """
def loop(S, I, solve, PS, PI, ref, noise, steps, ts, unreachable):
    p, m = I[R.I_P], I[R.I_M]
    y, y0 = np.empty(p), np.empty(p)
    buf = np.zeros(2, np.int64)
    out_u = S[I[R.O_OUT_U]:I[R.O_OUT_U] + m]
    for t in range(steps):
        PL.plant_output(PS, PI, y0)
        for r in range(p):
            y[r] = y0[r] + noise[t, r]
        t0 = now(buf)
        STEP(S, I, y, ref[t + 1], solve)
        ts[t] = now(buf) - t0
        unreachable[t] = I[R.I_UNREACHABLE]
        PL.plant_step(PS, PI, out_u)
"""
_LOOPS = {}


def _loop_for(step):
    """The timed closed loop compiled around the controller ``step`` (generic or
    specialised)."""
    if step not in _LOOPS:
        scope = {"np": np, "R": R, "PL": PL, "STEP": step, "now": _now}
        exec(_LOOP_SRC, scope)
        _LOOPS[step] = njit(scope["loop"])
    return _LOOPS[step]


def profile(cfg, specialise=False):
    b = build(cfg)
    ctrl = FastIMC.from_reference(b.controller, info=False, specialise=specialise)
    PS, PI = pack_plant(b.plant)
    steps = cfg.steps
    ts = np.zeros(steps, np.int64)
    unr = np.zeros(steps, np.int64)
    ref = np.ascontiguousarray(b.reference, float)
    noise = (np.zeros((steps, b.plant.p)) if b.noise is None
             else np.ascontiguousarray(b.noise[:steps], float))
    _loop_for(ctrl._step)(ctrl._S, ctrl._I, ctrl._solve, PS, PI, ref, noise, steps, ts, unr)
    us = ts / 1e3
    ne = min(ctrl.n_excitation, steps)
    closed, u = us[ne:], unr[ne:].astype(bool)
    return {"excitation_p50_us": float(np.median(us[:ne])) if ne else None,
            "reached_p50_us": float(np.median(closed[~u])) if np.any(~u) else None,
            "reached_mean_us": float(np.mean(closed[~u])) if np.any(~u) else None,
            "unreachable": int(u.sum()),
            "unreachable_p50_us": float(np.median(closed[u])) if np.any(u) else None,
            "unreachable_mean_us": float(np.mean(closed[u])) if np.any(u) else None,
            "mean_us": float(np.mean(us))}


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--config", default="examples/heat_exchanger.toml")
    ap.add_argument("--steps", type=int, default=None)
    ap.add_argument("--controller", default="",
                    help="keys merged into the [controller] table, as JSON")
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--specialise", action="store_true",
                    help="the kernels specialised on the model's shape")
    a = ap.parse_args(argv)
    if not sys.platform.startswith("linux"):
        sys.exit("kernel_profile.py reads the clock through Linux's libc")
    try:
        data = read_toml(a.config)
        if a.steps:
            data["steps"] = a.steps
        if a.controller:
            data.setdefault("controller", {}).update(json.loads(a.controller))
        cfg = parse_config(data)
    except (UModelError, json.JSONDecodeError) as exc:
        sys.exit(f"kernel_profile.py: {exc}")
    profile(cfg.with_overrides(steps=min(cfg.steps, 50)), a.specialise)   # compile / load
    runs = [profile(cfg, a.specialise) for _ in range(a.repeat)]
    best = {k: (min(r[k] for r in runs) if k.endswith("_us") and runs[0][k] is not None
                else runs[0][k]) for k in runs[0]}
    print(json.dumps(best, indent=2))


if __name__ == "__main__":
    main()
