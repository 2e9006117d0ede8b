"""A user's own plant and reference in a run file: ``[plant] type = "python"`` and
``"fmu"``, ``[reference] type = "file"``, ``"sine"`` and ``"multisine"``.

Plant keys, ``type = "python"``::

    factory = "my_plants:make_tank"   module:callable (the config file's folder is searched
                                      first), or "file.py:callable" relative to it
    params = { gamma1 = 0.7 }         keyword arguments of the factory (optional)
    u_min = [...]; u_max = [...]      required when the factory returns a python-control
                                      system; for a umodel.Plant, optional overrides
    dt = 5.0                          sample time (s) of a continuous-time system; for a
                                      Plant, an optional override
    x0 = [...]                        initial state of a python-control system (optional)

Plant keys, ``type = "fmu"``: ``path``, ``inputs``, ``outputs``, ``u_min``, ``u_max``,
``dt``, ``start`` (:mod:`umodel.config.fmu_plant`).

Reference keys::

    type = "file":      path = "ref.csv" | "ref.parquet" (relative to the config file);
                        one column per output in order, or columns named as the outputs;
                        an optional column "t" (s) resampled to the plant's dt
                        interpolation = "hold" (default; the last value at or before each
                        sample) | "linear"; past the end the last value is held
    type = "sine":      offset = [...], amplitude = [...] (per output), period = N
                        (samples), phase = [...] (radians, optional)
    type = "multisine": offset, amplitude (the peak deviation per output),
                        periods = [N1, N2, ...] (samples, Schroeder phases)
"""

from __future__ import annotations

import copy
import importlib
import importlib.util
import inspect
import sys
from pathlib import Path

import numpy as np

from ..errors import ConfigError, DimensionError, UModelError, numbers
from ..plants.base import Plant
from ..signals.references import from_table, multisine, sine
from .fmu_plant import FMU_KEYS
from .keys import key, read
from .run import REFERENCE_MAKERS, config_dir, register_plant, register_reference
from .schema import Table, describe

__all__ = ["python_plant", "load_factory", "read_columns", "PYTHON_KEYS", "FILE_KEYS",
           "SINE_KEYS", "MULTISINE_KEYS"]

#: ``[plant] type = "python"`` (docs/api.md)
PYTHON_KEYS = (
    key("factory", kind=str, form="`\"module:callable\"` or `\"file.py:callable\"`",
        doc="makes the plant; the config file's folder is searched first, a file is "
            "relative to it"),
    key("params", None, kind=dict, form="a table", doc="keyword arguments of the factory"),
    key("u_min", None, kind=np.ndarray, form="`m` numbers",
        doc="lower actuator limits: required for a python-control system; for a "
            "umodel.Plant, an override"),
    key("u_max", None, kind=np.ndarray, form="`m` numbers, each > `u_min`",
        doc="upper actuator limits (as `u_min`)"),
    key("dt", None, kind=float, min=0.0, strict_min=True,
        doc="sample time (s): required for a continuous-time python-control system; for a "
            "umodel.Plant, an override"),
    key("x0", None, kind=np.ndarray, form="one number per state",
        doc="initial state of a python-control system"),
)
_P = {k.name: k for k in PYTHON_KEYS}

#: ``[reference] type = "file"``
FILE_KEYS = (
    key("path", kind=str, form="a `.csv` or `.parquet` file",
        doc="relative to the config file; one column per output in order, or columns named "
            "as the outputs; an optional column `t` (s) is resampled to the plant's dt"),
    key("interpolation", "hold", choices=["hold", "linear"],
        doc="between the samples of `t`: the last value at or before each sample, or "
            "linear; past the end the last value is held"),
)
_OFFSET = key("offset", kind=np.ndarray, form="`p` numbers", doc="mean level, per output")
_PERIODIC = {k.name: k for k in (
    _OFFSET,
    key("amplitude", kind=np.ndarray, form="`p` numbers >= 0",
        doc="amplitude (the peak deviation of a multisine), per output"),
    key("period", kind=float, min=2.0, doc="period (samples)"),
    key("phase", None, kind=np.ndarray, form="`p` numbers", shown="0",
        doc="phase (radians), per output"),
    key("periods", kind=np.ndarray, form="numbers >= 2",
        doc="periods (samples) of the sines, summed with Schroeder phases"),
)}
#: ``[reference] type = "sine"``
SINE_KEYS = tuple(_PERIODIC[n] for n in ("offset", "amplitude", "period", "phase"))
#: ``[reference] type = "multisine"``
MULTISINE_KEYS = tuple(_PERIODIC[n] for n in ("offset", "amplitude", "periods"))


# ------------------------------------------------------------------ plants
def load_factory(spec: str, base: Path | None, key: str = "plant.factory"):
    """The callable named by ``"module:callable"`` or ``"file.py:callable"``."""
    if not isinstance(spec, str) or spec.count(":") != 1 or not all(spec.split(":")):
        raise ConfigError(key, f"expected 'module:callable' (e.g. 'my_plants:make_tank'), "
                               f"got {spec!r}")
    mod_name, attr = spec.split(":")
    try:
        if mod_name.endswith(".py"):
            path = Path(mod_name)
            if not path.is_absolute() and base is not None:
                path = base / path
            if not path.is_file():
                raise ConfigError(key, f"no such file: {str(path)!r}")
            name = f"umodel_user_{abs(hash(str(path.resolve())))}"
            spec_ = importlib.util.spec_from_file_location(name, path)
            module = importlib.util.module_from_spec(spec_)
            sys.modules[name] = module
            spec_.loader.exec_module(module)
        else:
            if base is not None and str(base) not in sys.path:
                sys.path.insert(0, str(base))
            module = importlib.import_module(mod_name)
    except ConfigError:
        raise
    except ModuleNotFoundError as exc:
        where = f" (searched {str(base)!r} first)" if base is not None else ""
        raise ConfigError(key, f"cannot import module {mod_name!r}{where}: {exc}")
    except Exception as exc:  # noqa: BLE001 - the user's module failed while importing
        raise ConfigError(key, f"importing {mod_name!r} failed: {type(exc).__name__}: {exc}")
    obj = module
    for part in attr.split("."):
        obj = getattr(obj, part, None)
        if obj is None:
            raise ConfigError(key, f"module {mod_name!r} has no attribute {attr!r}")
    if not callable(obj):
        raise ConfigError(key, f"{spec!r} is not callable (got {describe(obj)})")
    return obj


def _is_control_system(obj) -> bool:
    mod = type(obj).__module__ or ""
    return mod.split(".")[0] == "control" and hasattr(obj, "ninputs")


def check_plant(plant, key: str = "plant.factory") -> Plant:
    """A user's plant that keeps the Plant contract: sizes, limits, a finite first output."""
    from ..plants.base import checked_plant
    try:
        checked_plant(plant)
    except UModelError as exc:
        raise ConfigError(key, f"the factory's plant breaks the Plant protocol: "
                               f"{str(exc).removeprefix('plant: ')}")
    dt = getattr(plant, "dt", 1.0)
    if not (isinstance(dt, (int, float)) and np.isfinite(dt) and dt > 0):
        raise ConfigError(key, f"the plant's dt must be a number > 0, got {dt!r}")
    try:
        state = plant.initial_state()
        try:
            # (a number for p = 1 is one output, as checked_output takes it in the run)
            y = np.atleast_1d(np.asarray(plant.output(state), float))
        finally:
            plant.release(state)
    except UModelError as exc:
        raise ConfigError(key, f"the plant failed at its initial state: {exc}")
    except Exception as exc:  # noqa: BLE001
        raise ConfigError(key, f"the plant failed at its initial state: "
                               f"{type(exc).__name__}: {exc}")
    if y.shape != (plant.p,) or not np.all(np.isfinite(y)):
        raise ConfigError(key, f"the plant's output at its initial state must be "
                               f"{numbers(plant.p, 'finite numbers')}, got "
                               f"{np.round(y, 6).tolist()}")
    return plant


@register_plant("python", PYTHON_KEYS)
def python_plant(t: Table):
    """``[plant] type = "python"`` (keys in the module doc)."""
    base = config_dir()
    factory = load_factory(read(t, _P["factory"]), base)
    pt = read(t, _P["params"])                       # any keys: the factory's to check
    params = {} if pt is None else dict(pt.data)
    try:
        inspect.signature(factory).bind(**params)
    except TypeError as exc:
        raise ConfigError(t.key("params"), f"the factory does not take these keywords: {exc}")
    except ValueError:
        pass                                    # no signature (a builtin): just call it
    try:
        obj = factory(**params)
    except UModelError as exc:
        raise ConfigError(t.key("factory"), f"the factory raised: {exc}")
    except Exception as exc:  # noqa: BLE001 - the user's code
        # a factory taking **kwargs passes them on: a keyword refused further down is
        # still one of params
        key = "params" if (isinstance(exc, TypeError) and "keyword" in str(exc) and any(
            f"'{k}'" in str(exc) for k in params)) else "factory"
        raise ConfigError(t.key(key), f"the factory raised {type(exc).__name__}: {exc}")
    u_min, u_max, dt, x0 = (read(t, _P[n]) for n in ("u_min", "u_max", "dt", "x0"))
    if isinstance(obj, Plant):
        if x0 is not None:
            raise ConfigError(t.key("x0"), "x0 is for python-control systems; a umodel.Plant "
                                           "sets its own initial state")
        if u_min is not None or u_max is not None or dt is not None:
            obj = copy.copy(obj)
            for name, v in (("u_min", u_min), ("u_max", u_max)):
                if v is not None:
                    if v.size != obj.m:
                        raise ConfigError(t.key(name), f"expected a list of {numbers(obj.m)} "
                                                       f"(the plant's inputs), got {v.size}")
                    object.__setattr__(obj, name, v)
            if dt is not None:
                object.__setattr__(obj, "dt", dt)
            if np.any(obj.u_min >= obj.u_max):
                raise ConfigError(t.key("u_min"), "u_min must be < u_max")
        return check_plant(obj, t.key("factory"))
    if _is_control_system(obj):
        from ..plants.function import from_control
        if u_min is None:
            t.raw("u_min")                       # raises: missing required key
        if u_max is None:
            t.raw("u_max")
        for name, v in (("u_min", u_min), ("u_max", u_max)):
            if v.size != obj.ninputs:
                raise ConfigError(t.key(name), f"expected a list of {numbers(obj.ninputs)} "
                                               f"(the system's inputs), got {v.size}")
        bad = np.flatnonzero(u_min >= u_max)
        if bad.size:
            i = int(bad[0])
            raise ConfigError(t.key("u_min"), f"u_min[{i}] = {u_min[i]} must be < "
                                              f"u_max[{i}] = {u_max[i]}")
        try:
            plant = from_control(obj, u_min, u_max, dt=dt, x0=x0)
        except UModelError as exc:
            key = "dt" if str(exc).startswith("dt") else "x0" if "x0" in str(exc) else "factory"
            raise ConfigError(t.key(key), str(exc).split(": ", 1)[-1])
        return check_plant(plant, t.key("factory"))
    raise ConfigError(t.key("factory"), f"expected the factory to return a umodel.Plant or a "
                                        f"python-control system, got "
                                        f"{type(obj).__name__}")


@register_plant("fmu", FMU_KEYS)
def fmu_plant(t: Table):
    """``[plant] type = "fmu"`` (:mod:`umodel.config.fmu_plant`)."""
    from .fmu_plant import parse_fmu_plant
    return parse_fmu_plant(t, config_dir() or Path.cwd())


# -------------------------------------------------------------- references
def read_columns(path: Path, key: str) -> dict:
    """Columns of a CSV (a header row of names, or none: then ``c1, c2, ...``) or a
    Parquet file, as float arrays."""
    suffix = path.suffix.lower()
    if not path.is_file():
        raise ConfigError(key, f"no such file: {str(path)!r}")
    if suffix == ".parquet":
        try:
            import pandas as pd
        except ImportError:
            raise ConfigError(key, "reading Parquet needs pandas and pyarrow: "
                                   "pip install 'umodel[sweep]'")
        try:
            df = pd.read_parquet(path)
        except Exception as exc:  # noqa: BLE001
            raise ConfigError(key, f"cannot read {path.name!r} as Parquet: {exc}")
        try:
            return {str(c): df[c].to_numpy(float) for c in df.columns}
        except (TypeError, ValueError) as exc:
            raise ConfigError(key, f"every column must be numeric: {exc}")
    if suffix not in (".csv", ".txt"):
        raise ConfigError(key, f"expected a .csv or .parquet file, got {path.name!r}")
    try:
        text = path.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as exc:
        raise ConfigError(key, f"cannot read {str(path)!r}: {exc}")
    rows = [ln.split(",") for ln in text.splitlines() if ln.strip() and not ln.startswith("#")]
    if not rows:
        raise ConfigError(key, "the file has no rows")

    def numeric(row):
        try:
            [float(v) for v in row]
            return True
        except ValueError:
            return False
    header = None if numeric(rows[0]) else [h.strip().strip('"') for h in rows[0]]
    body = rows if header is None else rows[1:]
    width = len(header) if header else len(body[0])
    data = np.empty((len(body), width))
    for i, row in enumerate(body):
        if len(row) != width:
            raise ConfigError(key, f"line {i + (2 if header else 1)} has {len(row)} fields, "
                                   f"expected {width}")
        try:
            data[i] = [float(v) for v in row]
        except ValueError:
            raise ConfigError(key, f"line {i + (2 if header else 1)} holds a value that is "
                                   f"not a number")
    names = header or [f"c{i + 1}" for i in range(width)]
    return {n: data[:, i] for i, n in enumerate(names)}


@register_reference("file", FILE_KEYS)
def _file(t: Table, plant):
    raw = read(t, FILE_KEYS[0])
    path = Path(raw)
    if not path.is_absolute():
        path = (config_dir() or Path.cwd()) / path
    interp = read(t, FILE_KEYS[1])
    t.finish({"type", *(k.name for k in FILE_KEYS)})
    columns = read_columns(path, t.key("path"))
    # checked here, with the names of the outputs, so a wrong file is a config error
    try:
        from_table(columns, 2, plant.dt, plant.output_names_or_default(), plant.p, interp)
    except DimensionError as exc:
        raise ConfigError(t.key("path"), f"{path.name}: {exc}")
    return {"path": str(path), "columns": columns, "interpolation": interp}


def _make_file(spec, plant, n, rng):
    return from_table(spec["columns"], n, plant.dt, plant.output_names_or_default(),
                      plant.p, spec["interpolation"])


def _offset_amplitude(t: Table, plant):
    offset = read(t, _PERIODIC["offset"], length=plant.p)
    amplitude = read(t, _PERIODIC["amplitude"], length=plant.p)
    if np.any(amplitude < 0):
        raise ConfigError(t.key("amplitude"), "expected amplitudes >= 0")
    return offset, amplitude


@register_reference("sine", SINE_KEYS)
def _sine(t: Table, plant):
    offset, amplitude = _offset_amplitude(t, plant)
    period = read(t, _PERIODIC["period"])
    phase = read(t, _PERIODIC["phase"], length=plant.p, default=np.zeros(plant.p))
    t.finish({"type", *(k.name for k in SINE_KEYS)})
    return {"offset": offset, "amplitude": amplitude, "period": period, "phase": phase}


@register_reference("multisine", MULTISINE_KEYS)
def _multisine(t: Table, plant):
    offset, amplitude = _offset_amplitude(t, plant)
    periods = read(t, _PERIODIC["periods"])
    if np.any(periods < 2):
        raise ConfigError(t.key("periods"), "expected periods >= 2 samples")
    t.finish({"type", *(k.name for k in MULTISINE_KEYS)})
    return {"offset": offset, "amplitude": amplitude, "periods": periods}


REFERENCE_MAKERS["file"] = _make_file
REFERENCE_MAKERS["sine"] = lambda s, plant, n, rng: sine(s["offset"], s["amplitude"],
                                                         s["period"], n, s["phase"])
REFERENCE_MAKERS["multisine"] = lambda s, plant, n, rng: multisine(
    s["offset"], s["amplitude"], s["periods"], n)
