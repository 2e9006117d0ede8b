"""The run configuration (docs/contract.md section 1): load, check, and build the closed loop.

:func:`load_config` reads and checks a TOML file into a :class:`RunConfig`;
:func:`build` turns it into a plant, a controller, a reference and noise;
:func:`run` simulates it. Plants, references and controllers are looked up in the
registries ``PLANTS``, ``REFERENCES`` and ``CONTROLLERS``, so a new plant adds one builder.
"""

from __future__ import annotations

import copy
import tomllib
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any, Callable

import numpy as np

from ..control.imc import (ESTIMATORS, IMCConfig, UModelIMC, default_excitation_steps,
                           require_excitation)
from ..control.pid import PIDController, PIDGains, static_decoupler, tune_pid
from ..errors import ConfigError, UModelError
from ..inversion import REMEDIES, NewtonOptions
from ..model import A0Spec, UModel
from ..plants import HammersteinPlant, UModelPlant, heat_exchanger
from ..signals import random_steps, reachable_steps, steps as steps_reference, white_noise
from .schema import (Table, get_bool, get_float, get_int, get_matrix, get_matrix_list,
                     get_padded_rows, get_str, get_table, get_vector)

__all__ = ["RunConfig", "load_config", "read_toml", "parse_config", "build", "run", "Built",
           "PLANTS", "REFERENCES", "register_plant", "register_reference"]

PLANTS: dict[str, Callable[[Table], Any]] = {}
REFERENCES: dict[str, Callable] = {}


def register_plant(name):
    def deco(fn):
        PLANTS[name] = fn
        return fn
    return deco


def register_reference(name):
    def deco(fn):
        REFERENCES[name] = fn
        return fn
    return deco


@dataclass(frozen=True)
class RunConfig:
    """A checked run configuration; ``data`` is the raw TOML (for sweeps and logs)."""

    data: dict
    steps: int
    seed: int
    plant: Any
    noise_snr_db: float | None
    reference: dict
    controller: dict | None
    warmup: int | None

    def with_overrides(self, seed=None, steps=None) -> "RunConfig":
        data = copy.deepcopy(self.data)
        if seed is not None:
            data["seed"] = seed
        if steps is not None:
            data["steps"] = steps
        return parse_config(data)


# ---------------------------------------------------------------- loading
def load_config(path: str | Path) -> RunConfig:
    """Read and check a run configuration file."""
    return parse_config(read_toml(path))


def read_toml(path: str | Path) -> dict:
    """Parse a TOML file; an unreadable file or bad TOML is a :class:`ConfigError`."""
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")   # TOML is UTF-8
    except OSError as exc:
        raise ConfigError(str(path), f"cannot read file: {exc.strerror or exc}")
    except UnicodeDecodeError as exc:
        raise ConfigError(str(path), f"not valid TOML: not UTF-8 text ({exc.reason} at "
                                     f"byte {exc.start})")
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(str(path), f"not valid TOML: {exc}")
    return data


def parse_config(data: dict) -> RunConfig:
    """Check a run configuration given as a dict (the parsed TOML)."""
    top = Table(data, "")
    steps = get_int(top, "steps", min_value=1)
    seed = get_int(top, "seed", default=0, min_value=0)
    pt = get_table(top, "plant")
    ptype = get_str(pt, "type", choices=sorted(PLANTS))
    snr = get_float(pt, "noise_snr_db", default=None, min_value=-100.0, max_value=300.0)
    plant = PLANTS[ptype](pt)
    pt.finish(pt._used | {"type", "noise_snr_db"})
    rt = get_table(top, "reference")
    rtype = get_str(rt, "type", choices=sorted(REFERENCES))
    reference = REFERENCES[rtype](rt, plant)
    ct = get_table(top, "controller", default=None)
    controller = None
    if ct is not None:
        controller = _parse_controller(ct, plant)
    mt = get_table(top, "metrics", default=None)
    warmup = None
    if mt is not None:
        warmup = get_int(mt, "warmup", default=None, min_value=0)
        mt.finish()
    top.finish({"steps", "seed", "plant", "reference", "controller", "metrics"})
    if warmup is not None and warmup >= steps:
        raise ConfigError("metrics.warmup", f"expected fewer samples than steps = {steps}, "
                                            f"got {warmup}")
    return RunConfig(data, steps, seed, plant, snr, {"type": rtype, **reference},
                     controller, warmup)


# ------------------------------------------------------------------ plants
def _limits(t: Table, m: int | None):
    u_min = get_vector(t, "u_min", length=m)
    u_max = get_vector(t, "u_max", length=u_min.size)
    bad = np.flatnonzero(u_min >= u_max)
    if bad.size:
        i = int(bad[0])
        raise ConfigError(t.key("u_min"), f"u_min[{i}] = {u_min[i]} must be < u_max[{i}] = "
                                          f"{u_max[i]}")
    return u_min, u_max


def _len_hint(v):
    """Length of a raw list value, ``None`` if it is not a non-empty list."""
    return len(v) if isinstance(v, list) and v else None


def _agreed(*lengths):
    """The length all given hints agree on, else ``None`` (then no key is trusted)."""
    given = {n for n in lengths if n is not None}
    return given.pop() if len(given) == 1 else None


def _rows_hint(v):
    """Rows of the first matrix of a raw list of matrices."""
    return _len_hint(v[0]) if _len_hint(v) else None


@register_plant("hammerstein")
def _hammerstein(t: Table):
    # the shape b must have, from the other keys: p from a[0], m from the limits / poly;
    # so a 2x2 plant with a 2x3 b[0] is reported on b[0] (docs/contract.md section 3)
    d = t.data
    m_hint = _agreed(_len_hint(d.get("u_min")), _len_hint(d.get("u_max")),
                     _len_hint(d.get("poly")))
    b = get_matrix_list(t, "b", shape=(_rows_hint(d.get("a")), m_hint))
    p, m = b[0].shape
    a = get_matrix_list(t, "a", shape=(p, p), default=[], allow_empty=True)
    # one polynomial per input, each of its own degree (zero-padded to the longest)
    poly = get_padded_rows(t, "poly", rows=m, min_length=2)
    u_min, u_max = _limits(t, m)
    plant = HammersteinPlant.from_arrays(poly, a, b, u_min, u_max)
    if not plant.is_stable():
        raise ConfigError(t.key("a"), "the linear block is unstable (spectral radius >= 1)")
    return plant


@register_plant("heat-exchanger")
def _heat_exchanger(t: Table):
    u_min = get_vector(t, "u_min", length=2, default=None)
    u_max = get_vector(t, "u_max", length=2, default=None)
    cubic = get_float(t, "cubic", default=24.201)
    plant = heat_exchanger(u_min, u_max, cubic)
    if np.any(plant.u_min >= plant.u_max):
        raise ConfigError(t.key("u_min"), "u_min must be < u_max")
    return plant


@register_plant("umodel")
def _umodel(t: Table):
    # shape hints as for "hammerstein": p from c0 and a[0], m from the limits
    d = t.data
    coeffs = get_matrix_list(t, "coefficients", shape=(
        _agreed(_len_hint(d.get("c0")), _rows_hint(d.get("a"))),
        _agreed(_len_hint(d.get("u_min")), _len_hint(d.get("u_max")))))
    p, m = coeffs[0].shape
    c0 = get_vector(t, "c0", length=p)
    a = get_matrix_list(t, "a", shape=(p, p), default=[], allow_empty=True)
    u_min, u_max = _limits(t, m)
    plant = UModelPlant(c0=c0, a=np.asarray(a, float).reshape(-1, p, p),
                        coefficients=np.array(coeffs), u_min=u_min, u_max=u_max)
    if not plant.is_stable():
        raise ConfigError(t.key("a"), "the output recursion is unstable "
                                      "(spectral radius >= 1)")
    return plant


# -------------------------------------------------------------- references
@register_reference("steps")
def _steps(t: Table, plant):
    levels = get_matrix(t, "levels", shape=(None, plant.p))
    _within_output_range(t, "levels", levels, plant)
    hold = get_int(t, "hold", min_value=1)
    t.finish({"type", "levels", "hold"})
    return {"levels": levels, "hold": hold}


def _within_output_range(t: Table, key, values, plant):
    """Set points the plant cannot physically reach are a configuration error: the robot
    arm's joints end at hard stops (ERRATA 9: reject unreachable targets clearly)."""
    geometry = getattr(plant, "geometry", None)      # RobotArm.geometry (config/arm.py)
    if geometry is None:
        return
    lim = geometry.limits
    for index in np.ndindex(np.shape(values)):
        v, j = values[index], index[-1]
        if abs(v) > lim[j]:
            where = t.key(key) + "".join(f"[{k}]" for k in index)
            raise ConfigError(where, f"expected a joint angle within +/-{lim[j]:.4g} rad "
                                     f"(joint {j + 1}'s hard stops), got {v:g}")


@register_reference("random-steps")
def _random_steps(t: Table, plant):
    low = get_vector(t, "low", length=plant.p)
    high = get_vector(t, "high", length=plant.p)
    if np.any(low > high):
        raise ConfigError(t.key("low"), "low must be <= high")
    _within_output_range(t, "low", low, plant)
    _within_output_range(t, "high", high, plant)
    hold = get_int(t, "hold", min_value=1)
    t.finish({"type", "low", "high", "hold"})
    return {"low": low, "high": high, "hold": hold}


@register_reference("reachable-steps")
def _reachable(t: Table, plant):
    hold = get_int(t, "hold", min_value=1)
    margin = get_float(t, "margin", default=0.1, min_value=0.0, max_value=0.49)
    t.finish({"type", "hold", "margin"})
    try:
        plant.steady_state(plant.rest_input())
    except Exception as exc:  # noqa: BLE001
        raise ConfigError(t.key("type"), f"'reachable-steps' needs a plant with a steady "
                                         f"state: {exc}")
    return {"hold": hold, "margin": margin}


def make_reference(spec: dict, plant, n: int, rng: np.random.Generator) -> np.ndarray:
    """The reference ``r(0..n-1)`` of a checked reference spec."""
    kind = spec["type"]
    if kind == "steps":
        return steps_reference(spec["levels"], spec["hold"], n)
    if kind == "random-steps":
        return random_steps(spec["low"], spec["high"], spec["hold"], n, rng)
    if kind == "reachable-steps":
        return reachable_steps(plant, spec["hold"], n, rng, spec["margin"])
    maker = REFERENCE_MAKERS.get(kind)
    if maker is None:
        raise ConfigError("reference.type", f"unknown reference type {kind!r}")
    return maker(spec, plant, n, rng)


#: generators of reference types registered by other modules (e.g. the robot arm)
REFERENCE_MAKERS: dict[str, Callable] = {}


def reference_hold(spec: dict, plant) -> int:
    """Samples per level of a reference (the default metrics warm-up)."""
    if "hold" in spec:
        return int(spec["hold"])
    if "hold_s" in spec:
        return max(1, int(round(spec["hold_s"] / plant.dt)))
    return 0


# ------------------------------------------------------------- controllers
#: keys of the optional layers of the U-model IMC (horizon, supervisor, structure)
_LAYER_KEYS = {"horizon", "move_weight", "u_rate_max", "horizon_moves", "horizon_max_iter",
               "supervisor", "supervisor_after", "supervisor_tolerance", "supervisor_steps",
               "structure"}
_IMC_KEYS = {"type", "estimator", "learning_rate", "degree", "a0", "output_lags",
             "input_lags", "rbf_neurons", "rbf_width", "inverse", "singular_remedy",
             "newton_max_iter", "newton_tol", "newton_max_step", "newton_restarts",
             "newton_restart_cooldown",
             "excitation_steps", "excitation_hold", "excitation_band", "feedback_filter",
             "regressor_outputs", "rls_p0", "probe_after", "probe_amplitude",
             *_LAYER_KEYS}
_PID_KEYS = {"type", "kp", "ki", "kd", "derivative_filter", "decouple"}


def _parse_layers(t: Table, base: IMCConfig, m: int) -> dict:
    """The optional layers' keys (horizon, supervisor, structure; control/imc.py)."""
    from ..control.horizon import HorizonOptions
    from ..control.supervisor import SupervisorOptions
    h, sv = base.horizon, base.supervisor
    rate = None
    if "u_rate_max" in t:
        v = t.raw("u_rate_max")
        rate = (get_float(t, "u_rate_max", min_value=0.0, strict_min=True),) * m \
            if isinstance(v, (int, float)) and not isinstance(v, bool) \
            else tuple(get_vector(t, "u_rate_max", length=m))
        if any(not r > 0 for r in rate):
            raise ConfigError(t.key("u_rate_max"), "expected numbers > 0")
    horizon = HorizonOptions(
        horizon=get_int(t, "horizon", default=h.horizon, min_value=1, max_value=1000),
        move_weight=get_float(t, "move_weight", default=h.move_weight, min_value=0.0),
        u_rate_max=rate if rate is not None else h.u_rate_max,
        moves=get_int(t, "horizon_moves", default=h.moves, min_value=1),
        max_iter=get_int(t, "horizon_max_iter", default=h.max_iter, min_value=1))
    supervisor = SupervisorOptions(
        enabled=get_bool(t, "supervisor", default=sv.enabled),
        after=get_int(t, "supervisor_after", default=sv.after, min_value=1),
        tolerance=get_float(t, "supervisor_tolerance", default=sv.tolerance,
                            min_value=0.0, strict_min=True),
        steps=get_int(t, "supervisor_steps", default=sv.steps, min_value=1))
    structure = get_str(t, "structure", default=base.structure, choices=["fixed", "select"])
    return {"horizon": horizon, "supervisor": supervisor, "structure": structure}





def default_imc(plant) -> IMCConfig:
    """The project's recommended U-model IMC for ``plant``."""
    if isinstance(plant, UModelPlant):
        s = plant.structure()
        # the analysis of Sections 4-5 is about LMS-family updates: NLMS at half the bound
        return IMCConfig(degree=s.degree, a0=s.a0, estimator="nlms", learning_rate=0.5,
                         regressor_outputs="measured", feedback_filter=0.1)
    hook = getattr(plant, "default_controller", None)
    if hook is not None:
        return hook()
    return IMCConfig(estimator="rls", learning_rate=0.999)


def _parse_controller(t: Table, plant) -> dict:
    ctype = get_str(t, "type", default="umodel-imc", choices=["umodel-imc", "pid"])
    if ctype == "pid":
        out = {"type": "pid"}
        for k in ("kp", "ki", "kd"):
            if k in t:
                v = t.raw(k)
                out[k] = (np.full(plant.p, get_float(t, k, min_value=0.0))
                          if isinstance(v, (int, float)) and not isinstance(v, bool)
                          else get_vector(t, k, length=plant.p))
                if np.any(out[k] < 0):
                    raise ConfigError(t.key(k), "PID gains must be >= 0")
        given = [k for k in ("kp", "ki", "kd") if k in out]
        if given and len(given) < 3:
            missing = [k for k in ("kp", "ki", "kd") if k not in out]
            raise ConfigError(t.key(missing[0]), "give all of kp, ki, kd or none (none = "
                                                 "the project's tuned baseline)")
        out["derivative_filter"] = get_float(t, "derivative_filter", default=10.0,
                                             min_value=0.0, strict_min=True)
        out["decouple"] = get_bool(t, "decouple", default=True)
        t.finish(_PID_KEYS)
        if plant.p != plant.m:
            raise ConfigError(t.key("type"), f"pid needs as many inputs as outputs "
                                             f"({plant.p} outputs, {plant.m} inputs)")
        return out
    base = default_imc(plant)
    est = get_str(t, "estimator", default=base.estimator, choices=list(ESTIMATORS))
    lr_default = base.learning_rate if est == base.estimator else None
    lr = get_float(t, "learning_rate", default=lr_default, min_value=0.0, strict_min=True)
    a0 = A0Spec(
        kind=get_str(t, "a0", default=base.a0.kind, choices=["constant", "arx", "rbf",
                                                             "arx+rbf"]),
        output_lags=get_int(t, "output_lags", default=base.a0.output_lags, min_value=0),
        input_lags=get_int(t, "input_lags", default=base.a0.input_lags, min_value=0),
        rbf_neurons=get_int(t, "rbf_neurons", default=base.a0.rbf_neurons, min_value=1),
        rbf_width=get_float(t, "rbf_width", default=base.a0.rbf_width, min_value=0.0,
                            strict_min=True))
    newton = NewtonOptions(
        max_iter=get_int(t, "newton_max_iter", default=base.newton.max_iter, min_value=1),
        tol=get_float(t, "newton_tol", default=base.newton.tol, min_value=0.0,
                      strict_min=True),
        remedy=get_str(t, "singular_remedy", default=base.newton.remedy,
                       choices=list(REMEDIES)),
        max_step=get_float(t, "newton_max_step", default=base.newton.max_step,
                           min_value=0.0, strict_min=True),
        restarts=get_bool(t, "newton_restarts", default=base.newton.restarts),
        restart_cooldown=get_int(t, "newton_restart_cooldown",
                                 default=base.newton.restart_cooldown, min_value=0))
    cfg = IMCConfig(
        degree=get_int(t, "degree", default=base.degree, min_value=1, max_value=12),
        a0=a0, estimator=est, learning_rate=lr,
        rls_p0=get_float(t, "rls_p0", default=base.rls_p0, min_value=0.0, strict_min=True),
        inverse=get_str(t, "inverse", default=base.inverse, choices=["newton", "roots"]),
        newton=newton,
        excitation_steps=get_int(t, "excitation_steps", default=base.excitation_steps,
                                 min_value=0),
        excitation_hold=get_int(t, "excitation_hold", default=base.excitation_hold,
                                min_value=1),
        excitation_band=get_float(t, "excitation_band", default=base.excitation_band,
                                  min_value=0.0, strict_min=True, max_value=1.0),
        feedback_filter=get_float(t, "feedback_filter", default=base.feedback_filter,
                                  min_value=0.0, strict_min=True, max_value=1.0),
        regressor_outputs=get_str(t, "regressor_outputs", default=base.regressor_outputs,
                                  choices=["filtered", "measured"]),
        probe_after=get_int(t, "probe_after", default=base.probe_after, min_value=0),
        probe_amplitude=get_float(t, "probe_amplitude", default=base.probe_amplitude,
                                  min_value=0.0, max_value=0.5),
        **_parse_layers(t, base, plant.m))
    if cfg.inverse == "roots" and (plant.p, plant.m) != (1, 1):
        raise ConfigError(t.key("inverse"), "'roots' is for SISO plants only")
    require_excitation(cfg.estimator, cfg.excitation_steps, t.key("excitation_steps"))
    t.finish(_IMC_KEYS)
    return {"type": "umodel-imc", "imc": cfg}


# ------------------------------------------------------------------- build
@dataclass
class Built:
    """A run configuration turned into objects, ready for :func:`simulate`."""

    config: RunConfig
    plant: Any
    controller: Any
    reference: np.ndarray
    """``r(0..steps)``, one more sample than ``steps`` (``r(t+1)`` at the last step)."""
    noise: np.ndarray
    warmup: int
    model: UModel | None
    true_theta: np.ndarray | None


def metrics_warmup(cfg: RunConfig) -> int:
    """The first sample of the metrics: ``[metrics] warmup``, by default one hold of the
    reference, but never the whole run (half of it at most)."""
    if cfg.warmup is not None:
        return cfg.warmup
    return min(reference_hold(cfg.reference, cfg.plant), cfg.steps // 2)


def build(cfg: RunConfig, controller_override: dict | None = None) -> Built:
    """Make plant, reference, noise and controller of a checked configuration."""
    seq = np.random.SeedSequence(cfg.seed)
    r_rng, v_rng, c_rng = (np.random.default_rng(s) for s in seq.spawn(3))
    plant = cfg.plant
    reference = make_reference(cfg.reference, plant, cfg.steps + 1, r_rng)
    noise = white_noise(reference[:cfg.steps], cfg.noise_snr_db, v_rng)
    hold = reference_hold(cfg.reference, plant)
    warmup = metrics_warmup(cfg)
    spec = controller_override or cfg.controller or {"type": "umodel-imc",
                                                     "imc": default_imc(plant)}
    model = true_theta = None
    if spec["type"] == "pid":
        controller = make_pid(spec, plant, reference, warmup)
    else:
        imc = spec["imc"]
        model = UModel(plant.p, plant.m, imc.degree, imc.a0)
        if imc.excitation_steps is None and hold > 0:
            imc = replace(imc, excitation_steps=start_up_length(model, hold,
                                                                imc.structure == "select"))
        controller = UModelIMC(model, imc, plant.u_min, plant.u_max, c_rng,
                               u_rest=plant.rest_input())
        if isinstance(plant, UModelPlant) and model == plant.structure():
            true_theta = plant.true_theta(model)
    return Built(cfg, plant, controller, reference, noise, warmup, model, true_theta)


def start_up_length(model: UModel, hold: int, select: bool = False) -> int:
    """Default start-up excitation for a reference that holds each level ``hold`` samples.

    The controller's own default is ``clip(3 n, 30, 300)`` samples (``n`` parameters per
    output); with a step reference it is also kept within the first hold, so that the loop
    is closed by the first set-point change, but never below ``2 n`` samples (RLS needs
    more samples than parameters).
    """
    n = model.n_features
    if select:       # structure chosen from the start-up data (model/structure.py)
        from ..model.structure import select_length
        return select_length(model.p, model.m, hold)
    return int(min(default_excitation_steps(n), max(hold, 2 * n)))


def make_pid(spec: dict, plant, reference: np.ndarray, warmup: int) -> PIDController:
    """A PID from explicit gains, or tuned by :func:`tune_pid` (or the plant's own tuner)."""
    if "kp" in spec:
        gains = PIDGains(spec["kp"], spec["ki"], spec["kd"], spec["derivative_filter"])
        if spec.get("decouple", True):
            u0 = 0.5 * (plant.u_min + plant.u_max)
            gains = replace(gains, decoupler=static_decoupler(plant, u0), u0=u0)
    else:
        gains = tuned_pid(plant, reference, warmup, spec.get("decouple", True))
        gains = replace(gains, derivative_filter=spec.get("derivative_filter", 10.0))
    return PIDController(gains, plant.u_min, plant.u_max)


def tuned_pid(plant, reference, warmup, decouple=True) -> PIDGains:
    """The project's tuned baseline: the plant's own tuner if it has one, else ITAE.

    The ITAE is taken over :func:`pid_tuning_reference` when the plant has a steady-state
    map, else over the first samples of the run's own reference.
    """
    hook = getattr(plant, "tuned_pid", None)
    if hook is not None:
        return hook()
    hold = int(np.clip(warmup or 200, 50, 200))
    try:
        tuning, w = pid_tuning_reference(plant, hold), hold
    except UModelError:
        n = min(len(reference) - 1, 1600)
        tuning, w = reference[:n + 1], min(warmup, n // 2)
    return tune_pid(plant, tuning, warmup=w, decouple=decouple)


def pid_tuning_reference(plant, hold: int) -> np.ndarray:
    """Steps through the corners of the operating range, for tuning fixed gains.

    The levels are the steady states of the centre of the limits and of every corner of
    the limits shrunk by 10% at each end (at most 8 corners; more inputs take the
    corners along each axis), in a fixed order, each held ``hold`` samples, starting and
    ending at the centre. Fixed gains tuned over the whole range stay stable where the
    plant's gain is highest, as an engineer tuning for the worst case would have them.
    """
    lo = plant.u_min + 0.1 * (plant.u_max - plant.u_min)
    hi = plant.u_max - 0.1 * (plant.u_max - plant.u_min)
    mid = 0.5 * (lo + hi)
    m = plant.m
    if m <= 3:
        corners = [np.where([(k >> i) & 1 for i in range(m)], hi, lo) for k in range(2 ** m)]
    else:
        corners = [np.where(np.arange(m) == i, v, mid) for i in range(m) for v in (lo, hi)]
    inputs = [mid]
    for c in corners:
        inputs += [c, mid]
    levels = np.array([plant.steady_state(u) for u in inputs])
    return np.vstack([np.tile(levels[0], (hold, 1)), steps_reference(levels, hold,
                                                                     len(levels) * hold + 1)])


def run(cfg: RunConfig, record_parameters: bool = True):
    """Simulate a checked configuration; returns a :class:`SimulationResult`."""
    from ..simulation import simulate
    b = build(cfg)
    return simulate(b.plant, b.controller, b.reference, b.noise, cfg.steps, b.warmup,
                    record_parameters=record_parameters)
