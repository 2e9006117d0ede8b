"""The closed-loop simulator: plant -> measurement -> controller -> input -> plant.

One loop drives any :class:`~umodel.plants.Plant` with any controller that has
``step(y, r_next) -> (u, info)``; the real-time loop and the sweeps drive the same
controllers.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

from .metrics import tracking_metrics

__all__ = ["SimulationResult", "simulate", "DIVERGENCE_FACTOR"]

#: a run is declared diverged when ``|y°| > DIVERGENCE_FACTOR * (1 + max |r|)``
DIVERGENCE_FACTOR = 1e6

_FLAGS = ("exciting", "singular", "unreachable", "at_limit", "rejected", "updated")


@dataclass(frozen=True)
class SimulationResult:
    """Everything one closed-loop run produced. Arrays have one row per sample ``t``."""

    time: np.ndarray
    """Sample times ``t * dt``."""
    reference: np.ndarray
    """``r(t)``, set point for ``y(t)``."""
    output: np.ndarray
    """``y°(t)``, noise-free plant output."""
    measured: np.ndarray
    """``y(t) = y°(t) + v(t)``, what the controller saw."""
    inputs: np.ndarray
    """``u(t)``, chosen after ``y(t)``; acts on ``y(t+1)``."""
    model_output: np.ndarray
    """``y_m(t)``, the internal model's prediction of ``y(t)`` (NaN for PID)."""
    target: np.ndarray
    """``E(t+1)``, the controller input of the IMC loop (NaN for PID)."""
    mu: np.ndarray
    """Learning rate per output used at ``t`` (NaN where none)."""
    eta: np.ndarray
    """``eta(t) = 1 / ||phi||^2`` of the update at ``t`` (Eq. 25)."""
    yprime: np.ndarray
    """Model derivative ``|y'|`` per output at ``U(t-1)`` (Eq. 37)."""
    parameters: np.ndarray | None
    """``Theta`` after the update at ``t``, shape (steps, p, n); None for PID."""
    regressors: np.ndarray | None
    """``phi(t)``, the regressor built at ``t`` to predict ``y(t+1)``; None for PID."""
    flags: dict
    """Boolean arrays per sample: exciting, singular, unreachable, at_limit, rejected, updated."""
    metrics: dict
    """Tracking metrics (:func:`~umodel.simulation.metrics.tracking_metrics`)."""
    diverged: bool
    diverged_at: int | None
    seconds: float
    dt: float = 1.0
    output_names: tuple = ()
    input_names: tuple = ()
    info: dict = field(default_factory=dict)
    steps_requested: int | None = None
    """Samples the run was asked for (more than :attr:`steps` if the plant's output
    diverged; a controller that declares divergence is taken out of the loop and the
    input held, so its run goes on to the end)."""

    @property
    def steps(self) -> int:
        return len(self.time)

    def summary(self) -> dict:
        """The JSON object of ``umodel simulate --json`` (docs/contract.md section 2)."""
        asked = self.steps if self.steps_requested is None else self.steps_requested
        out = {"outputs": int(self.output.shape[1]), "inputs": int(self.inputs.shape[1]),
               "steps": int(asked), "steps_run": int(self.steps)}
        out.update(self.metrics)
        out["diverged"] = bool(self.diverged)
        out["diverged_at"] = self.diverged_at
        out["singular_jacobian_steps"] = int(np.sum(self.flags.get("singular", 0)))
        out["unreachable_steps"] = int(np.sum(self.flags.get("unreachable", 0)))
        out["rejected_samples"] = int(np.sum(self.flags.get("rejected", 0)))
        out["seconds"] = float(self.seconds)
        out.update(self.info)
        return out

    def columns(self) -> dict:
        """Named 1-D columns of the sampled signals, for logs."""
        cols = {"t": self.time}
        yn, un = self.output_names, self.input_names
        for i, name in enumerate(yn):
            cols[f"r_{name}"] = self.reference[:, i]
        for i, name in enumerate(yn):
            cols[f"y_{name}"] = self.output[:, i]
        for i, name in enumerate(yn):
            cols[f"ymeas_{name}"] = self.measured[:, i]
        for i, name in enumerate(yn):
            cols[f"ymodel_{name}"] = self.model_output[:, i]
        for i, name in enumerate(un):
            cols[f"u_{name}"] = self.inputs[:, i]
        for i, name in enumerate(yn):
            cols[f"mu_{name}"] = self.mu[:, i]
        for k in (*_FLAGS, *(k for k in self.flags if k not in _FLAGS)):
            if k in self.flags:
                cols[k] = self.flags[k].astype(int)
        return cols


def simulate(plant, controller, reference: np.ndarray, noise: np.ndarray | None = None,
             steps: int | None = None, warmup: int = 0,
             record_parameters: bool = True) -> SimulationResult:
    """Run ``controller`` against ``plant`` for ``steps`` samples.

    Parameters
    ----------
    plant : Plant
    controller
        Has ``step(y, r_next) -> (u, info)``; ``info`` may carry the fields of
        :class:`~umodel.control.imc.StepInfo`.
    reference : (steps + 1, p) array
        ``r(t)``; ``r(t+1)`` is handed to the controller at ``t``.
    noise : (steps, p) array, optional
        ``v(t)`` added to the measured output.
    warmup : int
        Samples left out of the metrics.
    """
    reference = np.asarray(reference, float)
    steps = len(reference) - 1 if steps is None else steps
    if reference.shape[0] < steps + 1:
        reference = np.vstack([reference, reference[-1:].repeat(steps + 1 - len(reference), 0)])
    p, m = plant.p, plant.m
    v = np.zeros((steps, p)) if noise is None else np.asarray(noise, float)
    Y0, Y, U = np.full((steps, p), np.nan), np.full((steps, p), np.nan), np.full((steps, m), np.nan)
    YM, E, MU, YP = (np.full((steps, p), np.nan) for _ in range(4))
    ETA = np.full(steps, np.nan)
    # controllers may add flags (the supervisor's "reexciting") and use reference preview
    flag_names = (*_FLAGS, *getattr(controller, "extra_flags", ()))
    flags = {k: np.zeros(steps, bool) for k in flag_names}
    preview = int(getattr(controller, "preview_length", 0) or 0)
    theta0 = getattr(controller, "theta", None)
    record = record_parameters and theta0 is not None
    TH = np.full((steps,) + theta0.shape, np.nan) if record else None
    PHI = None
    bound = DIVERGENCE_FACTOR * (1.0 + float(np.max(np.abs(reference))))

    t0 = time.perf_counter()
    state = plant.initial_state()
    diverged_at = None
    tripped = False
    n_done = steps
    for t in range(steps):
        y0 = plant.output(state)
        if not np.all(np.isfinite(y0)) or np.max(np.abs(y0)) > bound:
            # the plant's output itself diverged: nothing left to run
            diverged_at = t if diverged_at is None else diverged_at
            n_done = t
            break
        y = y0 + v[t]
        # after the controller declared divergence it is out of the loop, and the actuator
        # holds the last input it gave: the rest of the run, and its metrics, are what the
        # plant does then
        if not tripped:
            if preview:
                ahead = reference[t + 1:t + 1 + preview]
                controller.set_preview(np.vstack([ahead, np.repeat(
                    reference[-1:], preview - len(ahead), 0)]))
            u, info = controller.step(y, reference[t + 1])
            if info is not None:
                YM[t], E[t], MU[t], ETA[t], YP[t] = (info.y_model, info.target, info.mu,
                                                      info.eta, info.yprime)
                for k in flag_names:
                    flags[k][t] = getattr(info, k, False)
            if record and controller.theta.shape != TH.shape[1:]:
                record, TH, PHI = False, None, None   # the structure changed (selection)
            if record:
                TH[t] = controller.theta
                phi = getattr(controller, "_phi_prev", None)
                if phi is not None:
                    if PHI is None:
                        PHI = np.full((steps, phi.size), np.nan)
                    PHI[t] = phi
            if getattr(controller, "diverged", False):
                diverged_at, tripped = t, True
        Y0[t], Y[t], U[t] = y0, y, u
        state = plant.step(state, u)
    seconds = time.perf_counter() - t0

    sl = slice(0, n_done)
    metrics = tracking_metrics(reference[:steps][sl], Y0[sl], U[sl], plant.u_min,
                               plant.u_max, warmup, plant.dt)
    return SimulationResult(
        time=np.arange(n_done) * plant.dt, reference=reference[:steps][sl], output=Y0[sl],
        measured=Y[sl], inputs=U[sl], model_output=YM[sl], target=E[sl], mu=MU[sl],
        eta=ETA[sl], yprime=YP[sl],
        parameters=None if TH is None else TH[sl],
        regressors=None if PHI is None else PHI[sl],
        flags={k: f[sl] for k, f in flags.items()}, metrics=metrics,
        diverged=diverged_at is not None, diverged_at=diverged_at, seconds=seconds,
        dt=plant.dt, output_names=plant.output_names_or_default(),
        input_names=plant.input_names_or_default(), steps_requested=steps,
        info=dict(controller.run_info()) if hasattr(controller, "run_info") else {})
