"""The PID baseline on the compiled loop: a run, and the ITAE tuning, cached.

:func:`simulate_pid_fast` is :func:`umodel.simulation.simulate` of a fresh
:class:`~umodel.control.pid.PIDController` against a compiled plant;
:func:`tune_pid_fast` is :func:`umodel.control.pid.tune_pid` with that loop as its
simulator (the same grid, Nelder-Mead and cost), and keeps its result per plant, tuning
reference and settings, in memory and on disk (``$UMODEL_CACHE_DIR/pid``), so that a
table, a test suite or a second command does not tune the same baseline twice.
"""

from __future__ import annotations

import time

import numpy as np

from ..control.imc import DIVERGENCE_FACTOR
from ..control.pid import PIDController, PIDGains
from ..simulation.closed_loop import SimulationResult
from ..simulation.metrics import tracking_metrics
from ..tuning.cache import cached_gains, pid_cache_dir, tuning_key
from ..tuning.pid import tune_pid
from . import pid_kernels as PK
from .layout import pack_plant, supports_plant

__all__ = ["simulate_pid_fast", "tune_pid_fast", "pid_supported", "pid_cache_dir"]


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
        flags=flags, tracking=metrics, diverged=n < steps,
        diverged_at=n if n < steps else None, seconds=seconds, dt=plant.dt,
        output_names=plant.output_names_or_default(),
        input_names=plant.input_names_or_default(), steps_requested=steps)


def _key(plant, reference, warmup, decouple, u0, max_evals) -> str:
    return tuning_key("compiled", plant, reference, warmup, decouple, u0, max_evals,
                      pack_plant(plant))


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

    def tune():
        from . import prepare
        prepare(("pid_loop",), notify)
        if notify:
            notify("tuning the PID baseline on the compiled loop (ITAE, about 1 s; kept in "
                   f"{pid_cache_dir()})")
        return tune_pid(plant, reference, warmup, decouple, u0, max_evals,
                        simulate_fn=simulate_pid_fast)
    return cached_gains(key, tune, cache)
