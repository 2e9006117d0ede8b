"""The run configuration (docs/contract.md section 1): load, check, and build the closed loop.

:func:`load_config` reads and checks a TOML file into a :class:`RunConfig`;
:func:`build` turns it into a plant, a controller, a reference and noise;
:func:`run` simulates it. Plants, references and controllers are looked up in the
registries ``PLANTS``, ``REFERENCES`` and ``CONTROLLERS``, so a new plant adds one builder.
"""

from __future__ import annotations

import contextvars
import copy
import math
import os
import stat
import tomllib
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any, Callable

import numpy as np

from ..control.imc import (IMCConfig, default_excitation_steps,
                           require_excitation)
from ..control.pid import PIDController, PIDGains, static_decoupler
from ..tuning.pid import tune_pid
from ..errors import ConfigError, ParameterError, UModelError, UnreachableError
from ..model import UModel
from ..plants import HammersteinPlant, UModelPlant, heat_exchanger
from ..plants.base import recursion_steady_state
from ..signals import random_steps, reachable_steps, steps as steps_reference, white_noise
from .controllers import make_controller
from .schema import (MAX_DEPTH, Table, check_depth, get_bool, get_float, get_int,
                     get_matrix, get_matrix_list, get_padded_rows, get_str, get_table,
                     get_vector)

__all__ = ["RunConfig", "load_config", "read_toml", "parse_config", "build", "run", "Built",
           "PLANTS", "REFERENCES", "register_plant", "register_reference",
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
    _check_recorded_size(steps, plant, controller)
    _check_noise_level(snr, reference, plant, rtype)
    return RunConfig(raw, steps, seed, plant, snr, {"type": rtype, **reference},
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
    if not get_bool(t, "allow_unreachable", default=False):
        _within_steady_state_range(t, "levels", levels, plant)
    hold = get_int(t, "hold", min_value=1, max_value=MAX_STEPS)
    t.finish({"type", "levels", "hold", "allow_unreachable"})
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


def steady_state_range(plant) -> tuple[np.ndarray, np.ndarray] | None:
    """Per output, the least and greatest steady state of inputs within the limits.

    Exact for the plants whose steady state is a sum of one function per input (the
    Hammerstein plants, the heat exchanger, the U-model plant): the range over the box of
    limits is then the sum of each input's range. A plant of another type may offer
    ``steady_state_range() -> (lo, hi)``; ``None`` where no range is known.
    """
    hook = getattr(plant, "steady_state_range", None)
    if callable(hook):
        return hook()
    with np.errstate(over="ignore", invalid="ignore"):
        try:
            if isinstance(plant, HammersteinPlant):
                # y = G N(u), G = (I - sum a)^-1 sum b, N one polynomial per input
                gain = plant.dc_gain()
                polys = [gain[:, [j]] * plant.poly[j][None, :] for j in range(plant.m)]
                const = np.zeros(plant.p)
            elif isinstance(plant, UModelPlant):
                # y = (I - sum a)^-1 (c0 + sum_k C_k u^k): Eq. 5 at steady state
                inv = recursion_steady_state(plant.a, np.eye(plant.p))
                coef = np.einsum("ip,kpj->jik", inv, plant.coefficients)   # (m, p, M)
                polys = [np.concatenate([np.zeros((plant.p, 1)), coef[j]], axis=1)
                         for j in range(plant.m)]
                const = inv @ plant.c0
            else:
                return None
        except UModelError:
            return None
        lo, hi = const.copy(), const.copy()
        for j, rows in enumerate(polys):
            a, b = float(plant.u_min[j]), float(plant.u_max[j])
            for i, c in enumerate(rows):
                v = _poly_range(c, a, b)
                lo[i] += v[0]
                hi[i] += v[1]
    return lo, hi


def _poly_range(c: np.ndarray, a: float, b: float) -> tuple[float, float]:
    """Least and greatest value of ``sum_k c[k] u^k`` over ``a <= u <= b``: at an end or
    at a real root of the derivative inside (``numpy.polynomial``)."""
    from numpy.polynomial import polynomial as P
    points = [a, b]
    d = np.trim_zeros(P.polyder(c), "b")
    if d.size > 1 and np.all(np.isfinite(d)):
        roots = P.polyroots(d)
        points += [float(r.real) for r in roots
                   if abs(r.imag) <= 1e-9 * (1 + abs(r.real)) and a < r.real < b]
    values = P.polyval(np.array(points), c)
    return float(np.min(values)), float(np.max(values))


def _within_steady_state_range(t: Table, key, values, plant):
    """A set point outside the plant's steady-state range (inputs on their limits) is held
    by no input: the loop would sit on a limit for the whole run. A configuration
    error, named for the level (``reference.levels[i]``, ``reference.low[j]``), unless
    the reference says ``allow_unreachable = true`` (a study of the loop asked for the
    impossible)."""
    rng = steady_state_range(plant)
    if rng is None:
        return
    lo, hi = rng
    if not (np.all(np.isfinite(lo)) and np.all(np.isfinite(hi))):
        raise ConfigError(_plant_scale_key(plant), "the plant's steady-state output "
                                                   "overflows within its input limits")
    values = np.asarray(values, float)
    names = plant.output_names_or_default()
    for index in np.ndindex(values.shape):
        v, j = values[index], index[-1]
        tol = 1e-9 * (1.0 + abs(hi[j] - lo[j]) + abs(v))
        if v < lo[j] - tol or v > hi[j] + tol:
            where = t.key(key) + "".join(f"[{k}]" for k in index)
            if values.ndim == 2:     # a list of level vectors: name the level
                where = f"{t.key(key)}[{index[0]}]"
            raise ConfigError(where, f"{names[j]} = {v:g} is outside the plant's steady-"
                                     f"state range [{lo[j]:.4g}, {hi[j]:.4g}] for inputs "
                                     f"within u_min..u_max: no input holds it")


def _plant_scale_key(plant) -> str:
    """The key that sets the size of a plant's steady-state output (for messages)."""
    return {"heat-exchanger": "plant.cubic", "hammerstein": "plant.poly",
            "umodel": "plant.coefficients"}.get(plant.kind, "plant")


def _reference_bound(reference: dict, rtype: str, plant) -> tuple[float, str] | None:
    """Largest ``|r|`` a reference can take, and the key that sets it."""
    if rtype == "steps":
        return float(np.max(np.abs(reference["levels"]))), "reference.levels"
    if rtype == "random-steps":
        return (float(max(np.max(np.abs(reference["low"])),
                          np.max(np.abs(reference["high"])))), "reference.high")
    if rtype == "reachable-steps":
        rng = steady_state_range(plant)
        if rng is not None:
            return float(max(np.max(np.abs(rng[0])), np.max(np.abs(rng[1])))), \
                _plant_scale_key(plant)
    return None


def _check_noise_level(snr, reference: dict, plant, rtype: str):
    """The noise of ``noise_snr_db`` (``sigma = rms(r) / 10^(S/20)``, docs/contract.md
    section 1) must be a finite number, as must the reference it is scaled to."""
    bound = _reference_bound(reference, rtype, plant)
    if bound is None:
        return
    size, key = bound
    if not math.isfinite(size):
        raise ConfigError(key, "the reference's levels overflow within the plant's limits")
    if snr is not None and not math.isfinite(size * 10.0 ** (-snr / 20.0)):
        raise ConfigError("plant.noise_snr_db", f"noise of {snr:g} dB below a reference of "
                                                f"size {size:.3g} overflows")


def _check_recorded_size(steps: int, plant, controller):
    """A run records its parameters at every sample (``steps x p x n`` values, ``n`` the
    regressor length): bounded by :data:`MAX_RECORDED_VALUES`."""
    if controller is not None and controller["type"] == "pid":
        return
    imc = controller["imc"] if controller is not None else default_imc(plant)
    n = UModel(plant.p, plant.m, imc.degree, imc.a0).n_features
    values = steps * plant.p * n
    if values > MAX_RECORDED_VALUES:
        raise ConfigError("steps", f"{steps} steps of a model with {plant.p} x {n} "
                                   f"parameters record {values:.3g} values, more than the "
                                   f"{MAX_RECORDED_VALUES:.0e} a run may hold: fewer steps, "
                                   f"or a smaller model (degree, lags, rbf_neurons)")


@register_reference("random-steps")
def _random_steps(t: Table, plant):
    low = get_vector(t, "low", length=plant.p)
    high = get_vector(t, "high", length=plant.p)
    if np.any(low > high):
        raise ConfigError(t.key("low"), "low must be <= high")
    _within_output_range(t, "low", low, plant)
    _within_output_range(t, "high", high, plant)
    if not get_bool(t, "allow_unreachable", default=False):
        _within_steady_state_range(t, "low", low, plant)
        _within_steady_state_range(t, "high", high, plant)
    hold = get_int(t, "hold", min_value=1, max_value=MAX_STEPS)
    t.finish({"type", "low", "high", "hold", "allow_unreachable"})
    return {"low": low, "high": high, "hold": hold}


@register_reference("reachable-steps")
def _reachable(t: Table, plant):
    hold = get_int(t, "hold", min_value=1, max_value=MAX_STEPS)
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


def make_pid(spec: dict, plant, reference: np.ndarray, warmup: int) -> PIDController:
    """A PID from explicit gains, or tuned by :func:`tune_pid` (or the plant's own tuner).

    ``spec["tuner"]``, if given, replaces :func:`tune_pid` (same arguments; the compiled
    engine's :func:`umodel.fast.tune_pid_fast` through :func:`umodel.engine.pid_tuner`).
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


def tuned_pid(plant, reference, warmup, decouple=True, tune=None) -> PIDGains:
    """The project's tuned baseline: the plant's own tuner if it has one, else ITAE over
    :func:`pid_tuning_reference` (steps between steady states of the operating range);
    ``tune`` (default :func:`tune_pid`) does the tuning.

    Raises
    ------
    UnreachableError
        The plant has no steady state at some corner of its operating range (it did not
        settle there): fixed gains cannot be tuned over that range, and the tuner says so
        rather than tune on something else.
    """
    tune = tune_pid if tune is None else tune
    from ..tuning import PID_TUNERS
    tuner = PID_TUNERS.get(getattr(plant, "kind", None))
    if tuner is not None:
        return tuner(plant)
    hold = int(np.clip(warmup or 200, 50, 200))
    try:
        tuning = pid_tuning_reference(plant, hold)
    except UnreachableError as exc:
        raise UnreachableError(f"cannot tune the PID baseline: its tuning steps between the "
                               f"steady states of the operating range, and {exc}")
    return tune(plant, tuning, warmup=hold, decouple=decouple)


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
