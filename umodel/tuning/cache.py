"""Tuned PID gains kept in memory and on disk (``$UMODEL_CACHE_DIR/pid``), so that a table,
a test suite or a second command does not tune the same baseline twice.

Each entry is one JSON file named by a key. The compiled engine keys a built-in plant by
its packed arrays (:mod:`umodel.fast.pid`). A plant without a compiled form (a Python
class or functions, a python-control system, an FMU) is keyed by what it does:
:func:`response_fingerprint`, its outputs under a fixed probe input (fast levels, then
the tuning reference's operating points held), and by its static decoupler. An edit to
such a plant that changes that response tunes anew; one that does not (a comment, a
renamed variable) keeps the gains.
"""

from __future__ import annotations

import hashlib
import json
import os
import sys
import tempfile
import time

import numpy as np

from .._jitcache import user_cache_root
from ..control.pid import PIDGains

__all__ = ["TUNING_VERSION", "cached_gains", "pid_cache_dir", "response_fingerprint",
           "tune_pid_cached"]

#: bump when the tuning procedure changes: cached gains of another version are not used
TUNING_VERSION = 1

#: gains read or tuned in this process, by key
MEMORY: dict = {}

#: samples each probe level is held (slow plants move between levels)
PROBE_HOLD = 10

#: off a terminal, the Python engine's tuning says how far it got this often (seconds)
LINE_EVERY_S = 15.0


def pid_cache_dir():
    """Where tuned gains are kept: ``$UMODEL_CACHE_DIR/pid`` (see
    :func:`umodel._jitcache.user_cache_root`)."""
    return user_cache_root() / "pid"


def hash_arrays(h, arrays) -> None:
    """Feed each array's shape and float64 bytes to the hash ``h``."""
    for a in arrays:
        a = np.ascontiguousarray(np.asarray(a, float))
        h.update(str(a.shape).encode())
        h.update(a.tobytes())


def response_fingerprint(plant, n: int) -> np.ndarray | None:
    """The plant's outputs under a fixed probe input of about ``2 n`` samples; ``None`` where
    the plant fails on it or an output is not finite (such a plant is not cached: the
    tuning then runs, and reports what is wrong).

    The probe is, from the initial state, a seeded staircase of ``n`` samples of levels
    uniform between the limits, each held :data:`PROBE_HOLD` samples (every input, fast
    changes), then the inputs of the tuning reference's levels
    (:func:`~umodel.tuning.pid.operating_inputs`), each held an equal share of another
    ``n`` samples (the states the tuning visits, settled, as a slow plant reaches them).
    """
    from .pid import operating_inputs
    rng = np.random.default_rng(20261217)
    lo, hi = np.asarray(plant.u_min, float), np.asarray(plant.u_max, float)
    n = max(int(n), PROBE_HOLD)
    levels = lo + (hi - lo) * rng.random((n // PROBE_HOLD + 1, len(lo)))
    points = operating_inputs(plant)
    hold = max(1, n // len(points))
    probe = [levels[k // PROBE_HOLD] for k in range(n)]
    probe += [u for u in points for _ in range(hold)]
    out = np.empty((len(probe), plant.p))
    state = None
    try:
        state = plant.initial_state()
        for k, u in enumerate(probe):
            out[k] = plant.output(state)
            state = plant.step(state, np.asarray(u, float))
    except Exception:           # the tuning itself runs the plant and says what is wrong
        return None
    finally:
        if state is not None:
            try:
                plant.release(state)
            except Exception:
                pass
    return out if np.all(np.isfinite(out)) else None


def _to_json(g: PIDGains) -> dict:
    return {"kp": g.kp.tolist(), "ki": g.ki.tolist(), "kd": g.kd.tolist(),
            "derivative_filter": g.derivative_filter,
            "decoupler": None if g.decoupler is None else np.asarray(g.decoupler).tolist(),
            "u0": None if g.u0 is None else np.asarray(g.u0).tolist()}


def _from_json(d: dict) -> PIDGains:
    arr = (lambda v: None if v is None else np.asarray(v, float))
    return PIDGains(arr(d["kp"]), arr(d["ki"]), arr(d["kd"]), float(d["derivative_filter"]),
                    arr(d["decoupler"]), arr(d["u0"]))


def _read(key: str) -> PIDGains | None:
    path = pid_cache_dir() / f"{key}.json"
    try:
        return _from_json(json.loads(path.read_text(encoding="utf-8")))
    except (OSError, ValueError, KeyError, TypeError):
        return None


def _write(key: str, gains: PIDGains) -> None:
    folder = pid_cache_dir()
    try:
        folder.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(dir=folder, suffix=".tmp")
        with os.fdopen(fd, "w", encoding="utf-8") as fh:
            json.dump(_to_json(gains), fh)
        os.replace(tmp, folder / f"{key}.json")
    except OSError:       # a read-only cache: the gains are still returned
        pass


def cached_gains(key: str, tune, cache: bool = True) -> PIDGains:
    """The gains kept under ``key``, else ``tune()``'s, then kept (``cache=False``: tune
    anew and keep nothing)."""
    if not cache:
        return tune()
    gains = MEMORY.get(key) or _read(key)
    if gains is None:
        gains = tune()
        _write(key, gains)
    MEMORY[key] = gains
    return gains


def tuning_key(kind: str, plant, reference, warmup, decouple, u0, max_evals,
               arrays=()) -> str:
    """The cache key of one tuning: the procedure's version, ``kind`` (who keyed the
    plant), the plant's class, step, limits and ``arrays``, the tuning reference and the
    settings."""
    h = hashlib.sha256()
    h.update(json.dumps([TUNING_VERSION, kind, type(plant).__module__,
                         type(plant).__qualname__, float(plant.dt), int(warmup),
                         bool(decouple), int(max_evals)]).encode())
    hash_arrays(h, (plant.u_min, plant.u_max, reference,
                    np.zeros(0) if u0 is None else u0, *arrays))
    return h.hexdigest()[:32]


def tune_pid_cached(plant, reference, warmup: int = 0, decouple: bool = True, u0=None,
                    max_evals: int = 150, notify=None, why: str | None = None,
                    cache: bool = True) -> PIDGains:
    """:func:`~umodel.tuning.pid.tune_pid` on the Python reference engine, kept under the
    plant's response (:func:`response_fingerprint`) with the tuning reference and
    settings. A tuning that is not kept yet tells ``notify`` (if given) how many
    closed-loop runs it takes at most, ``why`` the Python engine runs it, and shows a
    progress bar on a terminal. ``cache=False`` tunes anew and keeps nothing.

    A plant with randomness of its own (process noise from a generator it keeps) answers
    the probe differently each time, so its gains are tuned each run."""
    from ..control.pid import static_decoupler
    from .pid import GRID_POINTS, tune_pid
    reference = np.asarray(reference, float)
    n = len(reference) - 1
    probe = response_fingerprint(plant, n) if cache else None
    key, extra = None, {}
    if probe is not None:
        # the decoupler's steady-state slope at u0 (a closed-form steady_state is not
        # in the response); the tuning takes it from here rather than compute it again
        mid = 0.5 * (plant.u_min + plant.u_max) if u0 is None else np.asarray(u0, float)
        K = static_decoupler(plant, mid) if decouple else None
        extra = {"decoupler": K}
        key = tuning_key("response", plant, reference, warmup, decouple, u0, max_evals,
                         (probe, np.zeros(0) if K is None else K))

    def tune():
        runs = GRID_POINTS + max_evals
        if notify:
            notify(f"tuning the PID on the Python reference engine"
                   f"{f' ({why})' if why else ''}: up to {runs} closed-loop runs of {n} "
                   f"samples, kept in {pid_cache_dir()}")
        # the project's progress bar (tqdm, as reproduce and sweep), on a terminal only
        from tqdm import tqdm
        bar = tqdm(total=runs, desc="tuning the PID", unit="run", file=sys.stderr,
                   disable=None if notify else True, leave=False)
        # off a terminal (a log, a pipe, CI) a line every LINE_EVERY_S instead of the bar
        lines = notify if notify and bar.disable else None
        t0 = last = time.monotonic()

        def progress(k, _):
            nonlocal last
            bar.update(k - bar.n)
            now = time.monotonic()
            if lines is not None and now - last >= LINE_EVERY_S:
                last = now
                lines(f"tuning the PID: {k} of up to {runs} runs ({now - t0:.0f} s)")
        try:
            return tune_pid(plant, reference, warmup, decouple, u0, max_evals,
                            progress=progress, **extra)
        finally:
            bar.close()
    return tune() if key is None else cached_gains(key, tune)
