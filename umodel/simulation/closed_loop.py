"""The closed-loop simulator: plant -> measurement -> controller -> input -> plant.

One loop drives any :class:`~umodel.plants.Plant` with any
:class:`~umodel.control.Controller` (``step(y, r_next) -> (u, info)``, ``reset``,
``diverged``); the real-time loop and the sweeps drive the same controllers.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

from ..control.imc import DIVERGENCE_FACTOR
from ..errors import DimensionError, DivergenceError, UModelError
from ..plants.base import checked_output, checked_plant
from .metrics import tracking_metrics

__all__ = ["SimulationResult", "simulate", "default_warmup", "as_reference", "run_reference",
           "DIVERGENCE_FACTOR"]

# DIVERGENCE_FACTOR (umodel.control.imc): a run is declared diverged when
# ``|y°| > DIVERGENCE_FACTOR * (1 + max |r|)``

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
    tracking: dict
    """Tracking metrics (:func:`~umodel.simulation.metrics.tracking_metrics`): ``rmse``,
    ``relative_rmse``, ``iae``, ``ise``, ``max_abs_error``, ``u_saturated_fraction``."""
    diverged: bool
    diverged_at: int | None
    seconds: float
    dt: float = 1.0
    output_names: tuple = ()
    input_names: tuple = ()
    info: dict = field(default_factory=dict)
    warmup: int = 0
    """First sample of the metrics' window."""
    steps_requested: int | None = None
    """Samples the run was asked for (more than :attr:`steps` if the plant's output
    diverged; a controller that declares divergence is taken out of the loop and the
    input held, so its run goes on to the end)."""

    @property
    def steps(self) -> int:
        return len(self.time)

    @property
    def metrics(self) -> dict:
        """The run's figures, the keys of ``umodel simulate --json`` (docs/contract.md
        section 2): the tracking metrics, ``diverged``, ``seconds``, the counts and what
        the controller's layers did (:meth:`summary`)."""
        return self.summary()

    def summary(self) -> dict:
        """The JSON object of ``umodel simulate --json`` (docs/contract.md section 2)."""
        asked = self.steps if self.steps_requested is None else self.steps_requested
        out = {"outputs": int(self.output.shape[1]), "inputs": int(self.inputs.shape[1]),
               "steps": int(asked), "steps_run": int(self.steps)}
        out.update(self.tracking)
        out["diverged"] = bool(self.diverged)
        out["diverged_at"] = self.diverged_at
        out["singular_jacobian_steps"] = int(np.sum(self.flags.get("singular", 0)))
        out["unreachable_steps"] = int(np.sum(self.flags.get("unreachable", 0)))
        out["rejected_samples"] = int(np.sum(self.flags.get("rejected", 0)))
        # docs/contract.md section 2: a result with rejected measurements or a metric that
        # is not a finite number is no result, diverged or not
        out["invalid"] = bool(out["rejected_samples"] > 0 or any(
            v is None for k in ("rmse", "iae", "ise", "max_abs_error")
            for v in (out.get(k) or [None])) or out.get("u_saturated_fraction") is None)
        out["seconds"] = float(self.seconds)
        out.update(self.info)
        return out

    def to_dataframe(self):
        """The sampled signals as a pandas DataFrame indexed by time
        (:func:`umodel.simulation.export.to_dataframe`)."""
        from .export import to_dataframe
        return to_dataframe(self)

    def save(self, path):
        """Write the sampled signals by file ending: ``.csv``, ``.parquet``, ``.mat``,
        ``.npz`` or ``.json`` (:func:`umodel.simulation.export.save`)."""
        from .export import save
        return save(self, path)

    def to_control(self):
        """The run as python-control's ``TimeResponseData``
        (:func:`umodel.simulation.export.to_control`)."""
        from .export import to_control
        return to_control(self)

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


def as_reference(reference, plant, steps: int | None = None) -> np.ndarray:
    """The reference ``r(0..steps)`` as a ``(steps + 1, p)`` float array.

    ``reference`` is an array (1-D for one output, or ``(n, p)``), or a callable ``r(t)`` of
    the time in seconds returning a scalar or ``p`` values, sampled at ``t = k dt``
    (then ``steps`` is required).
    """
    p = plant.p
    if callable(reference):
        if steps is None:
            raise DimensionError("steps: required when the reference is a function r(t)")
        dt = float(getattr(plant, "dt", 1.0))
        rows = []
        for k in range(int(steps) + 1):
            v = np.asarray(reference(k * dt), float).reshape(-1)
            if v.size == 1 and p > 1:
                v = np.repeat(v, p)
            if v.size != p:
                raise DimensionError(f"reference: r(t) returned {v.size} values at "
                                     f"t = {k * dt:g}, expected {p}")
            rows.append(v)
        r = np.array(rows)
    else:
        r = np.asarray(reference, float)
        if r.ndim == 1 and p == 1:
            r = r[:, None]
        if r.ndim != 2 or r.shape[1] != p or r.shape[0] < 1:
            raise DimensionError(f"reference: expected an array of shape (steps + 1, {p}), "
                                 f"got {r.shape}")
    if not np.all(np.isfinite(r)):
        raise DimensionError("reference: holds a value that is not a finite number")
    return r


def run_reference(reference, plant, steps: int | None = None) -> tuple[np.ndarray, int]:
    """The run's ``r(0..steps)`` (:func:`as_reference`, a shorter array holding its last
    row) and ``steps`` (default ``len(reference) - 1``)."""
    reference = as_reference(reference, plant, steps)
    steps = len(reference) - 1 if steps is None else int(steps)
    if steps < 1:
        raise DimensionError("reference: expected at least 2 samples (r(0) and r(1))")
    if reference.shape[0] < steps + 1:
        reference = np.vstack([reference, reference[-1:].repeat(steps + 1 - len(reference), 0)])
    return reference, steps


def default_warmup(reference: np.ndarray, steps: int, controller=None) -> int:
    """The metrics' warm-up when none is given: what ``umodel simulate`` uses.

    One hold of a piecewise-constant reference (the samples the first level is held);
    for a reference with no holds (a sine, recorded data) the controller's start-up
    excitation (``n_excitation``) where it has one, else 0. Never more than half the run.
    """
    r = np.asarray(reference, float)[:steps + 1]
    changes = np.flatnonzero(np.any(r[1:] != r[:-1], axis=1)) if len(r) > 1 else []
    if len(changes) == 0:
        hold = 0
    else:
        runs = np.diff(np.concatenate([[-1], changes, [len(r) - 1]]))
        # piecewise constant: every level held at least 2 samples
        hold = int(changes[0] + 1) if np.min(runs[:-1]) >= 2 else 0
    if hold == 0:
        hold = int(getattr(controller, "n_excitation", 0) or 0)
    return int(min(hold, steps // 2))


def _note_sample(exc: BaseException, method: str, t: int) -> None:
    """A note on ``exc``, raised by the plant's ``method``, naming the sample (its type
    and message stay the plant's own; the command line quotes the note). umodel's own
    errors name the sample already."""
    if not isinstance(exc, UModelError):
        exc.add_note(f"umodel: raised by the plant's {method}() at sample {t}")


def simulate(plant, controller, reference, noise: np.ndarray | None = None,
             steps: int | None = None, warmup: int | None = None,
             record_parameters: bool = True) -> SimulationResult:
    """Run ``controller`` against ``plant`` for ``steps`` samples.

    Parameters
    ----------
    plant : Plant
    controller : Controller
        Has ``step(y, r_next) -> (u, info)`` and ``diverged`` (:mod:`umodel.control.protocol`);
        ``info`` may carry the fields of :class:`~umodel.control.imc.StepInfo`.
    reference : (steps + 1, p) array, or callable
        ``r(t)``; ``r(t+1)`` is handed to the controller at ``t``. A shorter array holds
        its last row; a callable ``r(t)`` of the time in seconds (a scalar or a length-p
        vector) is sampled at ``t * plant.dt``; a 1-D array is one output's reference.
    noise : (steps, p) array, optional
        ``v(t)`` added to the measured output.
    steps : int, optional
        Samples to run (default: ``len(reference) - 1``).
    warmup : int, optional
        Samples left out of the metrics; default :func:`default_warmup` (one hold of the
        reference, as ``umodel simulate``).

    Returns
    -------
    SimulationResult

    Notes
    -----
    The input the controller returns is clipped to ``[u_min, u_max]`` before it reaches
    the plant, and the clipped input is recorded. :meth:`Plant.release` is called on every
    exit path.

    Examples
    --------
    >>> import umodel
    >>> from umodel.plants import heat_exchanger
    >>> plant = heat_exchanger()
    >>> ctl = umodel.default_controller(plant, hold=300, seed=0)
    >>> r = umodel.signals.steps([[1.0, 0.8], [2.0, 1.7]], 300, 1201)
    >>> res = umodel.simulate(plant, ctl, r)
    >>> res.steps, res.diverged, res.metrics["relative_rmse"][0] < 0.1
    (1200, False, True)
    """
    if steps is not None and (isinstance(steps, bool) or int(steps) != steps or steps < 1):
        raise DimensionError(f"steps: expected an integer >= 1, got {steps!r}")
    checked_plant(plant)
    reference, steps = run_reference(reference, plant, steps)
    p, m = plant.p, plant.m
    u_lo, u_hi = plant.u_min, plant.u_max
    if warmup is None:
        warmup = default_warmup(reference, steps, controller)
    v = np.zeros((steps, p)) if noise is None else np.asarray(noise, float)
    if v.shape != (steps, p):
        raise DimensionError(f"noise: expected shape ({steps}, {p}), got {v.shape}")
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
    diverged_at = None
    tripped = False
    n_done = steps
    state = plant.initial_state()
    try:
        for t in range(steps):
            try:
                y0 = checked_output(plant, state, f"at sample {t}")
            except Exception as exc:
                _note_sample(exc, "output", t)
                raise
            if not np.all(np.isfinite(y0)) or np.max(np.abs(y0)) > bound:
                # the plant's output itself diverged: nothing left to run
                diverged_at = t if diverged_at is None else diverged_at
                n_done = t
                break
            y = y0 + v[t]
            # after the controller declared divergence it is out of the loop, and the
            # actuator holds the last input it gave: the rest of the run, and its metrics,
            # are what the plant does then
            if not tripped:
                if preview:
                    ahead = reference[t + 1:t + 1 + preview]
                    controller.set_preview(np.vstack([ahead, np.repeat(
                        reference[-1:], preview - len(ahead), 0)]))
                u, info = controller.step(y, reference[t + 1])
                u = np.clip(np.asarray(u, float).reshape(m), u_lo, u_hi)
                if not np.all(np.isfinite(u)):
                    raise DivergenceError(f"the controller returned a non-finite input "
                                          f"at sample {t}: {u.tolist()}")
                if info is not None:
                    YM[t], E[t], MU[t], ETA[t], YP[t] = (info.y_model, info.target,
                                                          info.mu, info.eta, info.yprime)
                    for k in flag_names:
                        flags[k][t] = getattr(info, k, False)
                if record and controller.theta.shape != TH.shape[1:]:
                    record, TH, PHI = False, None, None   # the structure changed (selection)
                if record:
                    TH[t] = controller.theta
                    phi = getattr(controller, "regressor", None)
                    if phi is not None:
                        if PHI is None:
                            PHI = np.full((steps, phi.size), np.nan)
                        PHI[t] = phi
                if getattr(controller, "diverged", False):
                    diverged_at, tripped = t, True
            Y0[t], Y[t], U[t] = y0, y, u
            try:
                state = plant.step(state, u)
            except Exception as exc:
                _note_sample(exc, "step", t)
                raise
    finally:
        plant.release(state)
    seconds = time.perf_counter() - t0
    extra = getattr(controller, "run_info", None)
    info_out = dict(extra()) if callable(extra) else {}

    sl = slice(0, n_done)
    metrics = tracking_metrics(reference[:steps][sl], Y0[sl], U[sl], u_lo, u_hi, warmup,
                               plant.dt)
    return SimulationResult(
        time=np.arange(n_done) * plant.dt, reference=reference[:steps][sl], output=Y0[sl],
        measured=Y[sl], inputs=U[sl], model_output=YM[sl], target=E[sl], mu=MU[sl],
        eta=ETA[sl], yprime=YP[sl],
        parameters=None if TH is None else TH[sl],
        regressors=None if PHI is None else PHI[sl],
        flags={k: f[sl] for k, f in flags.items()}, tracking=metrics,
        diverged=diverged_at is not None, diverged_at=diverged_at, seconds=seconds,
        dt=plant.dt, output_names=plant.output_names_or_default(),
        input_names=plant.input_names_or_default(), warmup=int(warmup), steps_requested=steps,
        info=info_out)
