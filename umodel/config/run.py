"""The run configuration (docs/contract.md section 1): load, check, and build the closed loop.

:func:`load_config` reads and checks a TOML file into a :class:`RunConfig`;
:func:`build` turns it into a plant, a controller, a reference and noise;
:func:`run` simulates it. Plants, references and controllers are looked up in the
registries ``PLANTS``, ``REFERENCES`` and ``CONTROLLERS``, so a new plant adds one builder.
"""

from __future__ import annotations

import contextvars
import copy
import os
import stat
import tomllib
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable

import numpy as np

from ..control.imc import (IMCConfig, default_excitation_steps,
                           require_excitation)
from ..errors import ConfigError, DimensionError, ParameterError, UnreachableError
from ..model import UModel
from ..plants import UModelPlant
from ..signals import random_steps, reachable_steps, steps as steps_reference, white_noise
from .controllers import make_controller
from .keys import PLANT_KEYS, REFERENCE_KEYS, key, read
from .schema import (MAX_DEPTH, Table, check_depth, get_bool, get_float, get_int,
                     get_str, get_table,
                     get_vector)

__all__ = ["RunConfig", "load_config", "read_toml", "parse_config", "build", "Built",
           "PLANTS", "REFERENCES", "register_plant", "register_reference", "run_config",
           "steady_state_range", "MAX_STEPS", "MAX_LAGS", "MAX_RBF_NEURONS",
           "MAX_RECORDED_VALUES", "MAX_FILE_BYTES"]

# ------------------------------------------------------------------ bounds
# Upper bounds on sizes (docs/contract.md section 3): far beyond any run the paper or the
# examples make, and small enough that no configuration can exhaust the memory or run
# for days without saying so.

#: the bounds the parameters declare (umodel.params): samples of one run (``steps``,
#: ``--steps``, every ``hold``), ARX lags, RBF neurons, Newton iterations per sample
from ..params import MAX_LAGS, MAX_NEWTON_ITER, MAX_RBF_NEURONS, MAX_STEPS  # noqa: E402,F401
#: values recorded by a run: ``steps x p x n`` parameters (n regressor entries), 0.8 GB
MAX_RECORDED_VALUES = 100_000_000

PLANTS: dict[str, Callable[[Table], Any]] = {}
REFERENCES: dict[str, Callable] = {}

#: the key under which :func:`load_config` records the config file's folder in the raw
#: data, so that relative paths (``plant.path``, ``reference.path``, a factory's module)
#: resolve against it wherever the data is parsed again (sweeps, workers)
CONFIG_DIR_KEY = "__dir__"
_CONFIG_DIR: contextvars.ContextVar[Path | None] = contextvars.ContextVar("config_dir",
                                                                          default=None)


def config_dir() -> Path | None:
    """Folder of the configuration file being parsed (``None`` for a dict from Python)."""
    return _CONFIG_DIR.get()


def register_plant(name, keys=None):
    """Register ``fn(table) -> Plant`` as ``[plant] type = name``; ``keys`` (a tuple of
    :class:`~umodel.config.keys.Key`) are the keys it reads: their table in the docs, and
    every other key of the table is refused with a did-you-mean. Without ``keys`` the
    keys the builder read are the allowed ones."""
    def deco(fn):
        PLANTS[name] = fn
        if keys is not None:
            PLANT_KEYS[name] = tuple(keys)
        return fn
    return deco


def register_reference(name, keys=None):
    """Register ``fn(table, plant) -> dict`` as ``[reference] type = name`` (``keys`` as
    for :func:`register_plant`)."""
    def deco(fn):
        REFERENCES[name] = fn
        if keys is not None:
            REFERENCE_KEYS[name] = tuple(keys)
        return fn
    return deco


#: the keys every ``[plant]`` table takes, besides ``type`` and its type's own
COMMON_PLANT_KEYS = (
    key("noise_snr_db", None, kind=float, min=-100.0, max=300.0, shown="none (no noise)",
        doc="white Gaussian output noise `v(t)`, its power `noise_snr_db` dB below the "
            "reference's mean square (docs/contract.md, section 1)"),
)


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
    """Read and check a run configuration file (relative paths in it are relative to its
    folder)."""
    data = read_toml(path)
    data[CONFIG_DIR_KEY] = str(Path(path).resolve().parent)
    return parse_config(data)


#: largest configuration (or sweep) file read, in bytes (docs/contract.md section 3)
MAX_FILE_BYTES = 1 << 20


def read_toml(path: str | Path) -> dict:
    """Parse a TOML file; an unreadable file or bad TOML is a :class:`ConfigError`.

    Only a regular file (or a symbolic link to one) of at most :data:`MAX_FILE_BYTES`
    is read: a device (``/dev/zero``), a FIFO or a folder is refused before anything is
    read, so nothing can block or fill the memory.
    """
    path = Path(path)
    where = str(path)
    try:
        # O_NONBLOCK: opening a FIFO must not wait for a writer; fstat then refuses it
        fd = os.open(path, os.O_RDONLY | getattr(os, "O_NONBLOCK", 0))
    except OSError as exc:
        raise ConfigError(where, f"cannot read file: {exc.strerror or exc}")
    try:
        info = os.fstat(fd)
        if not stat.S_ISREG(info.st_mode):
            raise ConfigError(where, f"cannot read file: not a regular file "
                                     f"({_file_kind(info.st_mode)})")
        if info.st_size > MAX_FILE_BYTES:
            raise ConfigError(where, f"cannot read file: {info.st_size} bytes, more than "
                                     f"the {MAX_FILE_BYTES} a configuration may have")
        with os.fdopen(fd, "rb", closefd=False) as fh:
            raw = fh.read(MAX_FILE_BYTES + 1)
    except OSError as exc:
        raise ConfigError(where, f"cannot read file: {exc.strerror or exc}")
    finally:
        os.close(fd)
    if len(raw) > MAX_FILE_BYTES:      # grew since fstat
        raise ConfigError(where, f"cannot read file: more than {MAX_FILE_BYTES} bytes")
    try:
        text = raw.decode("utf-8")   # TOML is UTF-8
    except UnicodeDecodeError as exc:
        raise ConfigError(where, f"not valid TOML: not UTF-8 text ({exc.reason} at "
                                 f"byte {exc.start})")
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(where, f"not valid TOML: {exc}")
    except RecursionError:
        raise ConfigError(where, f"not valid TOML here: arrays or inline tables nested "
                                 f"more than {MAX_DEPTH} deep") from None
    check_depth(data)
    return data


def _file_kind(mode: int) -> str:
    for test, name in ((stat.S_ISDIR, "a folder"), (stat.S_ISCHR, "a character device"),
                       (stat.S_ISBLK, "a block device"), (stat.S_ISFIFO, "a FIFO"),
                       (stat.S_ISSOCK, "a socket")):
        if test(mode):
            return name
    return "not a file"


def parse_config(data: dict, base_dir: str | Path | None = None) -> RunConfig:
    """Check a run configuration given as a dict (the parsed TOML).

    ``base_dir`` is the folder relative paths are taken from (default: the one
    :func:`load_config` recorded, else the working directory).
    """
    if not isinstance(data, dict):
        raise ConfigError("", f"expected a table of keys, got {type(data).__name__}")
    check_depth(data)
    if base_dir is None:
        base_dir = data.get(CONFIG_DIR_KEY)
    token = _CONFIG_DIR.set(Path(base_dir) if base_dir is not None else None)
    try:
        return _parse_config(data)
    finally:
        _CONFIG_DIR.reset(token)


def _parse_config(raw: dict) -> RunConfig:
    data = {k: v for k, v in raw.items() if k != CONFIG_DIR_KEY}
    top = Table(data, "")
    steps = get_int(top, "steps", min_value=1, max_value=MAX_STEPS)
    seed = get_int(top, "seed", default=0, min_value=0)
    pt = get_table(top, "plant")
    ptype = get_str(pt, "type", choices=sorted(PLANTS))
    snr = read(pt, COMMON_PLANT_KEYS[0])
    plant = PLANTS[ptype](pt)
    common = {"type", *(k.name for k in COMMON_PLANT_KEYS)}
    own = PLANT_KEYS.get(ptype)
    pt.finish(common | ({k.name for k in own} if own is not None else pt._used))
    rt = get_table(top, "reference")
    rtype = get_str(rt, "type", choices=sorted(REFERENCES))
    reference = REFERENCES[rtype](rt, plant)
    own = REFERENCE_KEYS.get(rtype)
    rt.finish({"type", *(k.name for k in own)} if own is not None else None)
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
    _check_recorded_size(steps, plant, controller)
    _check_noise_level(snr, reference, plant, rtype)
    return RunConfig(raw, steps, seed, plant, snr, {"type": rtype, **reference},
                     controller, warmup)


def make_reference(spec: dict, plant, n: int, rng: np.random.Generator) -> np.ndarray:
    """The reference ``r(0..n-1)`` of a checked reference spec."""
    kind = spec["type"]
    if kind == "steps":
        return steps_reference(spec["levels"], spec["hold"], n)
    if kind == "random-steps":
        return random_steps(spec["low"], spec["high"], spec["hold"], n, rng)
    if kind == "reachable-steps":
        try:
            return reachable_steps(plant, spec["hold"], n, rng, spec["margin"])
        except UnreachableError as exc:
            raise ConfigError("reference.type", str(exc)) from None
        except DimensionError as exc:                  # the plant breaks its protocol
            raise ConfigError("plant", str(exc)) from None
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
def _imc_keys():
    from .keys import IMC_KEYS
    return {"type", *IMC_KEYS}


_PID_KEYS = {"type", "kp", "ki", "kd", "derivative_filter", "decouple"}


def default_imc(plant) -> IMCConfig:
    """The project's recommended U-model IMC for ``plant``."""
    if isinstance(plant, UModelPlant):
        s = plant.structure()
        # the analysis of Sections 4-5 is about LMS-family updates: NLMS at half the bound
        return IMCConfig(degree=s.degree, a0=s.a0, estimator="nlms", learning_rate=0.5,
                         regressor_outputs="measured", feedback_filter=0.1)
    from ..tuning import CONTROLLER_PRESETS
    preset = CONTROLLER_PRESETS.get(getattr(plant, "kind", None))
    if preset is not None:
        return preset(plant)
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
    from .keys import read_imc
    cfg = read_imc(t, default_imc(plant))
    rate = cfg.horizon.u_rate_max
    if rate is not None and len(rate) not in (1, plant.m):
        raise ConfigError(t.key("u_rate_max"), f"expected one number or a list of {plant.m} "
                                               f"(one per input), got {len(rate)}")
    if cfg.inverse == "roots" and (plant.p, plant.m) != (1, 1):
        raise ConfigError(t.key("inverse"), "'roots' is for SISO plants only")
    if cfg.inverse == "coincidence" and (not cfg.a0.has_arx or cfg.a0.has_rbf):
        raise ConfigError(t.key("inverse"), "'coincidence' needs an ARX A_0 without RBF "
                                            "features (a0 = \"arx\" or \"constant\")")
    try:
        require_excitation(cfg.estimator, cfg.excitation_steps)
    except ParameterError as exc:
        raise ConfigError(t.key("excitation_steps"), exc.detail) from None
    t.finish(_imc_keys())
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
    controller, model = make_controller(spec, plant, hold, c_rng, reference, warmup)
    true_theta = None
    if model is not None and isinstance(plant, UModelPlant) and model == plant.structure():
        true_theta = plant.true_theta(model)
    if cfg.warmup is None and hold == 0:
        # no holds (a sine, recorded data): the start-up excitation is left out instead
        warmup = min(int(getattr(controller, "n_excitation", 0)), cfg.steps // 2)
    return Built(cfg, plant, controller, reference, noise, warmup, model, true_theta)


def start_up_length(model: UModel, hold: int, select: bool = False) -> int:
    """Default start-up excitation for a reference that holds each level ``hold`` samples.

    The controller's own default is ``clip(3 n, 30, 300)`` samples (``n`` parameters per
    output); with a step reference it is also kept within the first hold, so that the loop
    is closed by the first set-point change, but never below ``2 n`` samples (RLS needs
    more samples than parameters).
    """
    n = model.n_features
    if select:       # structure chosen from the start-up data (control/structure.py)
        from ..control.structure import select_length
        return select_length(model.p, model.m, hold)
    return int(min(default_excitation_steps(n), max(hold, 2 * n)))


def run_config(cfg: RunConfig, record_parameters: bool = True):
    """Simulate a checked configuration; returns a :class:`SimulationResult`."""
    from ..simulation import simulate
    b = build(cfg)
    return simulate(b.plant, b.controller, b.reference, b.noise, cfg.steps, b.warmup,
                    record_parameters=record_parameters)


# the built-in plants and references register themselves (config/builtin.py), and the PID
# baseline is made in config/controllers.py: names kept here for their callers
from .builtin import (_check_noise_level, _check_recorded_size,  # noqa: E402,F401
                      steady_state_range)
from .controllers import make_pid, pid_tuning_reference, tuned_pid  # noqa: E402,F401
