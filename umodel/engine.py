"""Which engine runs a closed loop: the compiled kernels or the readable reference.

Every command that simulates (``simulate``, ``analyze``, ``reproduce``, ``sweep``, the PID
tuner) asks this module, so the choice is made in one place:

``fast``
    the compiled engine (:mod:`umodel.fast`): the whole closed loop compiled when the
    plant has a compiled form (Hammerstein, heat exchanger, U-model plant), else the
    compiled controller (:class:`~umodel.fast.FastIMC`) driven against the Python plant
    by :func:`umodel.simulation.simulate`. A PID is tuned and run on the compiled loop
    (:mod:`umodel.fast.pid`). What the kernels do not cover is an error
    (:class:`~umodel.errors.ConfigError` on ``--engine``).
``python``
    the readable reference everywhere (:func:`umodel.config.run`,
    :func:`umodel.simulation.simulate`, :func:`umodel.control.pid.tune_pid`).
``auto`` (the default)
    ``fast`` where it covers the run, else ``python``, with one line through ``notify``
    saying why.

**The hand-over (S4, S5 of :mod:`umodel.control.supervisor`).** The supervisor of the
default controller (RLS: :func:`umodel.control.imc.hands_over`) hands over to the
receding horizon when the one-step inverse keeps an input on a limit with the error
persisting, or chatters. The kernels do not run that test themselves (it sums its
window exactly, with ``math.fsum``): a compiled run is searched for the sample
afterwards (:func:`~umodel.control.supervisor.handover_at`, the controller's own test on
the recorded values), and a run where it comes is run again from the start, compiled,
by a controller told that sample (:meth:`umodel.fast.FastIMC.with_handover`), which
plans over the compiled horizon (:mod:`umodel.fast.horizon`) from it on, as the Python
controller does. Only a model the compiled horizon does not cover (an RBF part in
``A_0``) is run again on the Python engine, with one line through ``notify``. Runs where
the hand-over does not come (every run of the heat exchanger, and of the minimum-phase
random Hammerstein plants at 20 dB and without noise) are run once.

Coverage itself is decided by :func:`umodel.fast.layout.supports_controller` and
:func:`~umodel.fast.layout.supports_plant`, nowhere else. Results of the two engines
agree within the tolerances of ``tests/test_fast.py`` and have the same
:class:`~umodel.simulation.SimulationResult` fields (parameters, regressors, flags).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

from .errors import ConfigError

__all__ = ["ENGINES", "Plan", "run", "run_many", "build", "simulate", "simulator",
           "pid_tuner"]

ENGINES = ("auto", "fast", "python")

Notify = Callable[[str], None] | None


@dataclass(frozen=True)
class Plan:
    """How one run is executed."""

    kind: str
    """``"compiled"`` (the whole loop), ``"compiled-controller"`` (the compiled
    controller against the Python plant), ``"compiled-pid"`` (a PID on the compiled
    loop) or ``"python"`` (the reference)."""
    reason: str | None = None
    """Why the compiled engine was not used (``kind == "python"`` under ``auto``)."""

    @property
    def compiled(self) -> bool:
        return self.kind != "python"


def _check_engine(engine: str):
    if engine not in ENGINES:
        raise ConfigError("--engine", f"expected one of {', '.join(ENGINES)}, got {engine!r}")


def _fast():
    """``umodel.fast``, or the reason it cannot be used."""
    try:
        from . import fast
    except ImportError as exc:   # numba missing or broken
        return None, f"the compiled engine is unavailable ({exc})"
    return fast, None


def _plan_objects(plant, controller, engine: str) -> Plan:
    """The plan for a built plant and controller object."""
    _check_engine(engine)
    if engine == "python":
        return Plan("python")
    fast, why = _fast()
    if fast is not None:
        from .control.imc import UModelIMC
        from .control.pid import PIDController
        from .fast.layout import supports_controller, supports_plant
        if isinstance(controller, UModelIMC):
            if controller.t != 0:
                why = "the controller has already run (the compiled engine starts fresh)"
            elif not supports_controller(controller.config, controller.model):
                why = "the compiled kernels do not cover this controller configuration"
            elif supports_plant(plant):
                return Plan("compiled")
            else:
                return Plan("compiled-controller")
        elif isinstance(controller, fast.FastIMC):
            return Plan("compiled" if supports_plant(plant) else "compiled-controller")
        elif isinstance(controller, PIDController):
            if not supports_plant(plant):
                why = f"no compiled form of the {type(plant).__name__} plant for a PID loop"
            elif not fast.pid_supported(controller):
                why = "the PID controller has already run (the compiled engine starts fresh)"
            else:
                return Plan("compiled-pid")
        else:
            why = f"no compiled form of the controller {type(controller).__name__}"
    if engine == "fast":
        raise ConfigError("--engine", f"'fast' cannot run this: {why}")
    return Plan("python", why)


def simulate(plant, controller, reference, noise=None, steps=None, warmup: int | None = None,
             record_parameters: bool = True, engine: str = "auto", notify: Notify = None):
    """:func:`umodel.simulation.simulate` on the engine ``engine`` (see the module doc),
    with the same defaults (``warmup`` None: one hold of the reference,
    :func:`~umodel.simulation.closed_loop.default_warmup`)."""
    if warmup is None:
        from .simulation.closed_loop import default_warmup, run_reference
        warmup = default_warmup(*run_reference(reference, plant, steps), controller)
    plan = _plan_objects(plant, controller, engine)
    if plan.kind == "python":
        if plan.reason and notify:
            notify(f"running the Python reference engine: {plan.reason}")
        from .simulation import simulate as reference_simulate
        return reference_simulate(plant, controller, reference, noise, steps, warmup,
                                  record_parameters=record_parameters)
    from . import fast
    if plan.kind == "compiled-pid":
        fast.prepare(("pid_loop",), notify)
        return fast.simulate_pid_fast(plant, controller, reference, noise, steps, warmup)
    hz = ("horizon_s",) if _has_horizon(controller) else ()
    live = isinstance(controller, fast.FastIMC) and controller.live_handover
    if live:                 # it hands over by itself, sample by sample (FastIMC)
        fast.prepare(("imc_step", "horizon_s"), notify)
        from .simulation import simulate as loop
        return loop(plant, controller, reference, noise, steps, warmup,
                    record_parameters=record_parameters)
    if plan.kind == "compiled":
        fast.prepare(("closed_loop",) + hz, notify)
        # the compiled twin made here, so that a hand-over's second run starts from the
        # generator state this one started from (FastIMC.with_handover)
        ctrl = (controller if isinstance(controller, fast.FastIMC)
                else fast.FastIMC.from_reference(controller))
        res = fast.simulate_fast(plant, ctrl, reference, noise, steps, warmup,
                                 record_parameters=record_parameters)
    else:
        fast.prepare(("imc_step",) + hz, notify)
        ctrl = controller
        if not isinstance(ctrl, fast.FastIMC):
            ctrl = fast.FastIMC.from_reference(controller, info=True)
        from .simulation import simulate as loop
        res = loop(plant, ctrl, reference, noise, steps, warmup,
                   record_parameters=record_parameters)
    return _after_handover(res, plant, controller, ctrl, reference, noise, steps, warmup,
                           record_parameters, engine, notify)


def _has_horizon(controller) -> bool:
    """Whether the controller plans over a receding horizon from its first sample."""
    return controller.config.horizon.horizon > 1


def _handover_sample(res, ctrl) -> int | None:
    """The sample at which the controller ``ctrl`` of a compiled run ``res`` would have
    handed over to the receding horizon (S4), or ``None``."""
    from .control.imc import hands_over
    from .control.supervisor import handover_at
    if not hands_over(ctrl.config):
        return None
    return handover_at(ctrl.config.supervisor, res.measured, res.inputs, res.reference,
                       res.flags["exciting"], res.flags["rejected"], ctrl.n_excitation,
                       ctrl.u_min, ctrl.u_max, end=res.diverged_at,
                       unreachable=res.flags["unreachable"])


def _handover_model(res, ctrl, at: int):
    """S6 on the record of the compiled run ``res``: the longer model and its replayed
    state the controller goes on with at the hand-over sample ``at``, or ``None``
    (:func:`umodel.control.imc.handover_model`, on the samples the Python controller
    keeps, :func:`umodel.control.supervisor.handover_data`)."""
    from .control.imc import handover_model
    from .control.supervisor import handover_data
    Y, U, before = handover_data(res.measured, res.inputs, res.flags["rejected"], at,
                                 ctrl.u_rest)
    return handover_model(ctrl.config, ctrl.model, Y, U, before)


def _after_handover(res, plant, controller, ctrl, reference, noise, steps, warmup,
                    record_parameters, engine, notify):
    """``res``, or the run again from the start, handing over at the sample the
    supervisor hands over in ``res`` (the module doc): compiled where the kernels cover
    the horizon, else on the Python engine, with one line through ``notify``."""
    at = _handover_sample(res, ctrl)
    if at is None:
        return res
    from . import fast
    from .fast.layout import horizon_covers, supports_plant
    if horizon_covers(ctrl.model):
        fast.prepare(("horizon_s",), notify)
        again = ctrl.with_handover(at, _handover_model(res, ctrl, at))
        if supports_plant(plant):
            return fast.simulate_fast(plant, again, reference, noise, steps, warmup,
                                      record_parameters=record_parameters)
        from .simulation import simulate as loop
        return loop(plant, again, reference, noise, steps, warmup,
                    record_parameters=record_parameters)
    if engine == "fast":
        raise ConfigError("--engine", f"'fast' cannot run this: the supervisor hands over "
                                      f"to the receding horizon at sample {at}, which the "
                                      f"kernels do not cover for this model")
    if notify:
        notify(f"running the Python reference engine from the start: the supervisor hands "
               f"over to the receding horizon (N = {ctrl.config.supervisor.handover}) at "
               f"sample {at}, which the kernels do not cover for this model")
    python_ctrl = ctrl.reference_twin()   # the Python twin, its generator rewound
    from .simulation import simulate as reference_simulate
    return reference_simulate(plant, python_ctrl, reference, noise, steps, warmup,
                              record_parameters=record_parameters)


def simulator(engine: str = "auto", notify: Notify = None) -> Callable:
    """A function with the signature of :func:`umodel.simulation.simulate` that runs on
    ``engine`` (for :func:`umodel.experiments.reproduce`)."""
    _check_engine(engine)

    def run_on_engine(plant, controller, reference, noise=None, steps=None, warmup=0,
                      record_parameters=True):
        return simulate(plant, controller, reference, noise, steps, warmup,
                        record_parameters, engine, notify)
    return run_on_engine


# ------------------------------------------------------------ configurations
def pid_tuner(engine: str = "auto", notify: Notify = None) -> Callable:
    """The PID tuning function of ``engine`` for :func:`umodel.config.run.tuned_pid`:
    :func:`umodel.fast.tune_pid_fast` (the ITAE tuning on the compiled loop), or the
    reference :func:`~umodel.tuning.pid.tune_pid` where the kernels do not run (``python``,
    numba missing, a plant without a compiled form). Both keep their gains
    (:mod:`umodel.tuning.cache`). The tuner's ``notify`` attribute is ``notify``, for
    what :func:`~umodel.config.run.tuned_pid` has to say about the tuning."""
    _check_engine(engine)
    fast, why = (None, "--engine python") if engine == "python" else _fast()
    if fast is None and engine == "fast":
        raise ConfigError("--engine", f"'fast' cannot run this: {why}")

    def tune(plant, reference, warmup=0, decouple=True, **kwargs):
        if fast is not None:
            from .fast.layout import supports_plant
            if supports_plant(plant):
                return fast.tune_pid_fast(plant, reference, warmup, decouple,
                                          notify=notify, **kwargs)
            if engine == "fast":
                raise ConfigError("--engine", f"'fast' cannot tune a PID on the "
                                              f"{type(plant).__name__} plant")
            why_python = f"no compiled form of the {type(plant).__name__} plant"
        else:
            why_python = why
        from .tuning.cache import tune_pid_cached
        return tune_pid_cached(plant, reference, warmup, decouple, notify=notify,
                               why=why_python, **kwargs)
    tune.notify = notify
    return tune


def _with_tuner(cfg, engine, notify):
    """The controller spec of ``cfg`` with the engine's PID tuner attached (a tuned PID
    only), else ``None``."""
    spec = cfg.controller
    if spec is None or spec.get("type") != "pid" or "kp" in spec:
        return None
    tuner = pid_tuner(engine, notify)
    return None if tuner is None else dict(spec, tuner=tuner)


def build(cfg, engine: str = "auto", notify: Notify = None):
    """:func:`umodel.config.build`, with a tuned PID tuned on ``engine``."""
    from .config.run import build as build_config
    _check_engine(engine)
    return build_config(cfg, controller_override=_with_tuner(cfg, engine, notify))


def run(cfg, engine: str = "auto", record_parameters: bool = True, notify: Notify = None):
    """:func:`umodel.config.run` on ``engine``: a checked run configuration simulated,
    a :class:`~umodel.simulation.SimulationResult` returned."""
    b = build(cfg, engine, notify)
    return simulate(b.plant, b.controller, b.reference, b.noise, cfg.steps, b.warmup,
                    record_parameters, engine, notify)


def run_many(cfgs, engine: str = "auto", notify: Notify = None) -> list:
    """Many run configurations: on the compiled engine, those whose whole loop compiles in
    batches of equal structure and length (one parallel compiled call each), the others
    one by one through :func:`run`. Results in the order of ``cfgs``; no parameter
    records."""
    _check_engine(engine)
    out = [None] * len(cfgs)
    groups: dict = {}
    fast = _fast()[0] if engine != "python" else None
    for k, cfg in enumerate(cfgs):
        b = build(cfg, engine, notify)
        plan = _plan_objects(b.plant, b.controller, engine)
        if plan.kind != "compiled" or fast is None:
            out[k] = simulate(b.plant, b.controller, b.reference, b.noise, cfg.steps,
                              b.warmup, False, engine, notify)
            continue
        if not groups:    # the kernels first, announced (a FastIMC loads them)
            fast.prepare(("closed_loop",), notify)
        if _has_horizon(b.controller):
            fast.prepare(("horizon_s",), notify)
        ctrl = fast.FastIMC.from_reference(b.controller, info=False)
        key = (fast.batch_key(b.plant, ctrl), cfg.steps)
        groups.setdefault(key, []).append((k, b, ctrl))
    for members in list(groups.values()):
        if len(members) == 1:        # one run: the single loop (no batch kernel to load)
            k, b, ctrl = members[0]
            out[k] = simulate(b.plant, ctrl, b.reference, b.noise, b.config.steps,
                              b.warmup, False, engine, notify)
            members.clear()
    if any(groups.values()):
        fast.prepare(("closed_loop",), notify)
    for members in groups.values():
        if not members:
            continue
        res = fast.simulate_batch([b.plant for _, b, _ in members],
                                  [c for _, _, c in members],
                                  [b.reference for _, b, _ in members],
                                  [b.noise for _, b, _ in members],
                                  members[0][1].config.steps,
                                  [b.warmup for _, b, _ in members])
        for (k, b, ctrl), r in zip(members, res):
            out[k] = _after_handover(r, b.plant, b.controller, ctrl, b.reference, b.noise,
                                     b.config.steps, b.warmup, False, engine, notify)
    return out
