"""The controller a run gets: the one :func:`default_controller` returns from Python and
``umodel simulate`` builds from a run file, by the same code."""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from ..control.imc import UModelIMC
from ..control.pid import PIDController, PIDGains, static_decoupler
from ..errors import ConfigError, UnreachableError
from ..model import UModel
from ..signals import steps as steps_reference
from ..tuning.cache import tune_pid_cached
from ..tuning.pid import operating_inputs
from .schema import Table

__all__ = ["default_controller", "make_controller", "controller_rng", "make_pid",
           "tuned_pid", "pid_tuning_reference"]


def controller_rng(seed: int) -> np.random.Generator:
    """The controller's generator of a run with master ``seed`` (the third child of
    ``SeedSequence(seed)``; the reference and the noise take the first two)."""
    return np.random.default_rng(np.random.SeedSequence(seed).spawn(3)[2])


def make_controller(spec: dict, plant, hold: int, rng: np.random.Generator,
                    reference: np.ndarray | None = None, warmup: int = 0):
    """The controller of a checked ``[controller]`` spec, and its model (``None`` for PID).

    ``hold`` is the reference's samples per level (0 if it has none): with a step
    reference the start-up excitation is sized to end within the first hold
    (:func:`~umodel.config.run.start_up_length`).
    """
    from .run import start_up_length
    if spec["type"] == "pid":
        return make_pid(spec, plant, reference, warmup), None
    imc = spec["imc"]
    model = UModel(plant.p, plant.m, imc.degree, imc.a0)
    if imc.excitation_steps is None and hold > 0:
        imc = replace(imc, excitation_steps=start_up_length(model, hold,
                                                            imc.structure == "select"))
    return UModelIMC(model, imc, plant.u_min, plant.u_max, rng,
                     u_rest=plant.rest_input()), model


def default_controller(plant, hold: int | None = None, seed: int = 0, reference=None,
                       **overrides):
    """The controller ``umodel simulate`` builds for ``plant``.

    Parameters
    ----------
    plant : Plant
    hold : int, optional
        Samples each level of a step reference is held; the start-up excitation then ends
        within the first hold, as ``umodel simulate`` sizes it. ``None``: no holds (a
        sine, recorded data), the controller's own default length.
    seed : int
        The run's master seed (the controller draws its start-up excitation from the same
        child generator as ``umodel simulate`` with ``seed = seed``).
    reference : array (samples, outputs), optional
        The run's reference. Only ``type="pid"`` reads it, and only for a plant without
        steady states to step between (an integrating plant): its PID is then tuned on
        the reference's first samples, as ``umodel simulate`` tunes it when ``hold`` is
        the reference's hold.
    **overrides
        Keys of the ``[controller]`` table (docs/contract.md), checked the same way:
        ``estimator="nlms"``, ``learning_rate=0.5``, ``degree=2``, ``type="pid"``, ...

    Returns
    -------
    Controller
        A :class:`~umodel.control.imc.UModelIMC` (or a tuned
        :class:`~umodel.control.pid.PIDController` for ``type="pid"``).

    Examples
    --------
    >>> import umodel
    >>> from umodel.plants import heat_exchanger
    >>> ctl = umodel.default_controller(heat_exchanger(), hold=300, seed=0)
    >>> ctl.config.estimator, ctl.config.degree, ctl.n_excitation
    ('rls', 3, 51)
    >>> umodel.default_controller(heat_exchanger(), degree=2).config.degree
    2
    """
    from ..plants.base import checked_plant
    from .run import _parse_controller, default_imc
    checked_plant(plant)
    if hold is not None and (isinstance(hold, bool) or int(hold) != hold or hold < 1):
        raise ConfigError("hold", f"expected an integer >= 1 or None, got {hold!r}")
    if isinstance(seed, bool) or int(seed) != seed or seed < 0:
        raise ConfigError("seed", f"expected an integer >= 0, got {seed!r}")
    if overrides:
        spec = _parse_controller(Table(dict(overrides), ""), plant)
    else:
        spec = {"type": "umodel-imc", "imc": default_imc(plant)}
    if reference is not None:
        from ..simulation.closed_loop import as_reference
        reference = as_reference(reference, plant)
    h = int(hold or 0)
    warmup = h
    controller, _ = make_controller(spec, plant, h, controller_rng(int(seed)), reference,
                                    warmup)
    return controller


def make_pid(spec: dict, plant, reference: np.ndarray, warmup: int) -> PIDController:
    """A PID from explicit gains, or tuned by :func:`tuned_pid`.

    ``spec["tuner"]``, if given, replaces :func:`~umodel.tuning.cache.tune_pid_cached`
    (same arguments; the compiled engine's :func:`umodel.fast.tune_pid_fast` through
    :func:`umodel.engine.pid_tuner`).
    """
    if "kp" in spec:
        gains = PIDGains(spec["kp"], spec["ki"], spec["kd"], spec["derivative_filter"])
        if spec.get("decouple", True):
            u0 = 0.5 * (plant.u_min + plant.u_max)
            gains = replace(gains, decoupler=static_decoupler(plant, u0), u0=u0)
    else:
        gains = tuned_pid(plant, reference, warmup, spec.get("decouple", True),
                          tune=spec.get("tuner"))
        gains = replace(gains, derivative_filter=spec.get("derivative_filter", 10.0))
    return PIDController(gains, plant.u_min, plant.u_max)


#: samples of the run's own reference the PID baseline is tuned on when the plant has no
#: steady state to step between (an integrating plant): as long as the corner steps of
#: :func:`pid_tuning_reference` of three inputs (10 levels of 200 samples)
OWN_REFERENCE_TUNING = 2000


def tuned_pid(plant, reference, warmup, decouple=True, tune=None) -> PIDGains:
    """The project's tuned baseline: the plant's own tuner if it has one, else ITAE over
    :func:`pid_tuning_reference` (steps between steady states of the operating range);
    ``tune`` (default :func:`~umodel.tuning.cache.tune_pid_cached`, the reference
    :func:`~umodel.tuning.pid.tune_pid` with its gains kept) does the tuning.

    A plant without a steady state at some corner of its operating range (it did not
    settle there: an integrating plant, a level fed against a fixed outflow) has no
    steps between steady states to tune on. The gains are then tuned on the first
    :data:`OWN_REFERENCE_TUNING` samples of the run's own ``reference``, and the
    tuner's ``notify`` (the attribute of :func:`umodel.engine.pid_tuner`'s tuner, if
    any) says so in one line.

    Raises
    ------
    UnreachableError
        Neither: the plant has no steady state at a corner and no ``reference`` is
        given.
    """
    tune = tune_pid_cached if tune is None else tune
    from ..tuning import PID_TUNERS
    tuner = PID_TUNERS.get(getattr(plant, "kind", None))
    if tuner is not None:
        return tuner(plant)
    hold = int(np.clip(warmup or 200, 50, 200))
    try:
        tuning = pid_tuning_reference(plant, hold)
    except UnreachableError as exc:
        if reference is None or len(reference) < 2:
            raise UnreachableError(f"cannot tune the PID baseline: its tuning steps between "
                                   f"the steady states of the operating range, and {exc} "
                                   f"(from Python, give the run's reference: "
                                   f"default_controller(plant, type='pid', reference=r))")
        tuning = np.asarray(reference, float)[:OWN_REFERENCE_TUNING + 1]
        hold = min(int(warmup or 0), (len(tuning) - 1) // 2)   # half of it scored at least
        notify = getattr(tune, "notify", None)
        if notify is not None:
            notify(f"the PID baseline is tuned on the run's own reference (its first "
                   f"{len(tuning) - 1} samples): {exc}")
    return tune(plant, tuning, warmup=hold, decouple=decouple)


def pid_tuning_reference(plant, hold: int) -> np.ndarray:
    """Steps through the corners of the operating range, for tuning fixed gains.

    The levels are the steady states of the centre of the limits and of every corner of
    the limits shrunk by 10% at each end (at most 8 corners; more inputs take the
    corners along each axis), in a fixed order, each held ``hold`` samples, starting and
    ending at the centre. Fixed gains tuned over the whole range stay stable where the
    plant's gain is highest, as an engineer tuning for the worst case would have them.
    """
    levels = np.array([plant.steady_state(u) for u in operating_inputs(plant)])
    return np.vstack([np.tile(levels[0], (hold, 1)), steps_reference(levels, hold,
                                                                     len(levels) * hold + 1)])
