"""The PID baseline on the compiled loop: a run, and the ITAE tuning, cached.

:func:`simulate_pid_fast` is :func:`umodel.simulation.simulate` of a fresh
:class:`~umodel.control.pid.PIDController` against a compiled plant;
:func:`tune_pid_fast` is :func:`umodel.control.pid.tune_pid` with that loop as its
simulator (the same grid, Nelder-Mead and cost), and keeps its result per plant, tuning
reference and settings, in memory and on disk (``$UMODEL_CACHE_DIR/pid``), so that a
table, a test suite or a second command does not tune the same baseline twice.
"""

from __future__ import annotations

import hashlib
import json
import os
import tempfile
import time

import numpy as np

from .._jitcache import user_cache_root
from ..control.imc import DIVERGENCE_FACTOR
from ..control.pid import PIDController, PIDGains
from ..tuning.pid import tune_pid
from ..simulation.closed_loop import SimulationResult
from ..simulation.metrics import tracking_metrics
from . import pid_kernels as PK
from .layout import pack_plant, supports_plant

__all__ = ["simulate_pid_fast", "tune_pid_fast", "pid_supported", "pid_cache_dir"]

#: bump when the tuning procedure changes: cached gains of another version are not used
_TUNING_VERSION = 1

_MEMORY: dict = {}


def pid_supported(controller) -> bool:
    """A fresh :class:`PIDController` (no sample seen yet)."""
    return (isinstance(controller, PIDController) and controller._y_prev is None
            and not hasattr(controller, "_u") and not np.any(controller._I)
            and not np.any(controller._D))


def _pack(ctrl: PIDController):
    g = ctrl.gains
    p, m = ctrl.p, ctrl.m
    G = np.zeros(PK.g_size(p, m))
    for k, v in ((PK.G_KP, g.kp), (PK.G_KI, g.ki), (PK.G_KD, g.kd)):
        G[k * p:(k + 1) * p] = np.asarray(v, float)
    G[6 * p:6 * p + m] = ctrl.u0
    G[6 * p + m:6 * p + m + m * p] = np.asarray(ctrl.K, float).reshape(-1)
    return G, float(g.derivative_filter)


def simulate_pid_fast(plant, controller: PIDController, reference, noise=None, steps=None,
                      warmup: int = 0, record_parameters: bool = True) -> SimulationResult:
    """:func:`umodel.simulation.simulate` of a fresh PID against a compiled plant.

    The record is the reference's for a PID: outputs, inputs, metrics; the IMC
    columns (model output, target, rates) NaN, every flag False, no parameters."""
    reference = np.asarray(reference, float)
    steps = len(reference) - 1 if steps is None else steps
    if reference.shape[0] < steps + 1:
        reference = np.vstack([reference,
                               reference[-1:].repeat(steps + 1 - len(reference), 0)])
    reference = np.ascontiguousarray(reference)
    p, m = plant.p, plant.m
    v = (np.zeros((steps, p)) if noise is None
         else np.ascontiguousarray(np.asarray(noise, float)[:steps]))
    PS, PI = pack_plant(plant)
    G, nfilt = _pack(controller)
    Y0, Y, U = (np.full((steps, p), np.nan), np.full((steps, p), np.nan),
                np.full((steps, m), np.nan))
    bound = DIVERGENCE_FACTOR * (1.0 + float(np.max(np.abs(reference))))
    t0 = time.perf_counter()
    n = int(PK.pid_loop(G, nfilt, PS, PI, np.asarray(controller.u_min, float),
                        np.asarray(controller.u_max, float), reference, v, steps, bound,
                        Y0, Y, U))
    seconds = time.perf_counter() - t0
    sl = slice(0, n)
    ref = reference[:steps][sl]
    nan_p = np.full((n, p), np.nan)
    metrics = tracking_metrics(ref, Y0[sl], U[sl], plant.u_min, plant.u_max, warmup,
                               plant.dt)
    flags = {k: np.zeros(n, bool) for k in ("exciting", "singular", "unreachable",
                                            "at_limit", "rejected", "updated")}
    return SimulationResult(
        time=np.arange(n) * plant.dt, reference=ref, output=Y0[sl], measured=Y[sl],
        inputs=U[sl], model_output=nan_p, target=nan_p.copy(), mu=nan_p.copy(),
        eta=np.full(n, np.nan), yprime=nan_p.copy(), parameters=None, regressors=None,
        flags=flags, metrics=metrics, diverged=n < steps,
        diverged_at=n if n < steps else None, seconds=seconds, dt=plant.dt,
        output_names=plant.output_names_or_default(),
        input_names=plant.input_names_or_default(), steps_requested=steps)


def pid_cache_dir():
    """Where tuned gains are kept: ``$UMODEL_CACHE_DIR/pid`` (see
    :func:`umodel._jitcache.user_cache_root`)."""
    return user_cache_root() / "pid"


def _key(plant, reference, warmup, decouple, u0, max_evals) -> str:
    PS, PI = pack_plant(plant)
    h = hashlib.sha256()
    h.update(json.dumps([_TUNING_VERSION, type(plant).__name__, float(plant.dt), int(warmup),
                         bool(decouple), int(max_evals)]).encode())
    for a in (PS, PI, plant.u_min, plant.u_max, reference,
              np.zeros(0) if u0 is None else u0):
        a = np.ascontiguousarray(np.asarray(a, float))
        h.update(str(a.shape).encode())
        h.update(a.tobytes())
    return h.hexdigest()[:32]


def _gains_to_json(g: PIDGains) -> dict:
    return {"kp": g.kp.tolist(), "ki": g.ki.tolist(), "kd": g.kd.tolist(),
            "derivative_filter": g.derivative_filter,
            "decoupler": None if g.decoupler is None else np.asarray(g.decoupler).tolist(),
            "u0": None if g.u0 is None else np.asarray(g.u0).tolist()}


def _gains_from_json(d: dict) -> PIDGains:
    arr = (lambda v: None if v is None else np.asarray(v, float))
    return PIDGains(arr(d["kp"]), arr(d["ki"]), arr(d["kd"]), float(d["derivative_filter"]),
                    arr(d["decoupler"]), arr(d["u0"]))


def _read_cached(key):
    path = pid_cache_dir() / f"{key}.json"
    try:
        return _gains_from_json(json.loads(path.read_text(encoding="utf-8")))
    except (OSError, ValueError, KeyError, TypeError):
        return None


def _write_cached(key, gains):
    folder = pid_cache_dir()
    try:
        folder.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(dir=folder, suffix=".tmp")
        with os.fdopen(fd, "w", encoding="utf-8") as fh:
            json.dump(_gains_to_json(gains), fh)
        os.replace(tmp, folder / f"{key}.json")
    except OSError:       # a read-only cache: the gains are still returned
        pass


def tune_pid_fast(plant, reference, warmup: int = 0, decouple: bool = True, u0=None,
                  max_evals: int = 150, notify=None, cache: bool = True) -> PIDGains:
    """:func:`umodel.control.pid.tune_pid` on the compiled loop, cached.

    The same procedure (decoupler, grid, Nelder-Mead on the logarithms of the gains,
    ITAE of the noise-free run) with :func:`simulate_pid_fast` as its simulator. The
    result is kept under a hash of the plant's arrays, the tuning reference and the
    settings (:func:`pid_cache_dir`); ``cache=False`` tunes anew.

    Parameters
    ----------
    notify : callable, optional
        Receives one line before a tuning that is not cached.
    """
    if not supports_plant(plant):
        from ..errors import ParameterError
        raise ParameterError("tune_pid_fast.plant",
                             f"no compiled form of {type(plant).__name__}")
    reference = np.asarray(reference, float)
    key = _key(plant, reference, warmup, decouple, u0, max_evals)
    if cache:
        gains = _MEMORY.get(key) or _read_cached(key)
        if gains is not None:
            _MEMORY[key] = gains
            return gains
    from . import prepare
    prepare(("pid_loop",), notify)
    if notify:
        notify("tuning the PID baseline on the compiled loop (ITAE, about 1 s; kept in "
               f"{pid_cache_dir()})")
    gains = tune_pid(plant, reference, warmup, decouple, u0, max_evals,
                     simulate_fn=simulate_pid_fast)
    if cache:
        _MEMORY[key] = gains
        _write_cached(key, gains)
    return gains
