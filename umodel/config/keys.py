"""One schema for the keys of a run file: each key's type, default, bounds and
documentation are declared once, and the reader, the error messages and the key tables of
docs/configuration.md (checked by the test suite) come from there.

``[controller]``: each key names the library parameter it sets (:data:`IMC_KEYS`), and
that parameter's declaration (:func:`umodel.params.param`) is the only place its facts
live. The reader is :func:`read_imc`, the error messages a
:class:`~umodel.errors.ParameterError` of the library turned into the key path
(:func:`key_of`), the table :func:`markdown_table`.

``[plant]`` and ``[reference]``: each type's parser declares a table of :class:`Key`
next to it (``umodel/config/builtin.py``, ``arm.py``, ``user.py``, ``fmu_plant.py``) and
registers it with the type (:data:`PLANT_KEYS`, :data:`REFERENCE_KEYS`). A key that sets
a library parameter takes that parameter's declaration (:func:`field_key`: the robot
arm's ``ArmParams`` and ``RobotArm`` fields); the others declare theirs in the table
(:func:`key`). :func:`read` reads a key as its declaration says, :func:`path_of` names the
key of a library :class:`~umodel.errors.ParameterError`, :func:`keys_table` writes the
table, and the keys a table does not declare are refused with a did-you-mean
(:meth:`~umodel.config.schema.Table.finish`).

    python -m umodel.config.tables        # print the tables of docs/configuration.md
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import MISSING, dataclass
from typing import Any, Callable

import numpy as np

from ..control.horizon import HorizonOptions
from ..control.imc import DEFAULT_RATES, IMCConfig
from ..control.supervisor import SupervisorOptions
from ..errors import ConfigError, ParameterError
from ..inversion import NewtonOptions
from ..model import A0Spec
from ..params import ParamSpec
from .schema import Table, get_bool, get_float, get_int, get_str, get_table, get_vector

__all__ = ["IMC_KEYS", "PID_KEYS", "read_imc", "key_of", "markdown_table", "Key", "key",
           "field_key", "read", "path_of", "keys_table", "PLANT_KEYS", "REFERENCE_KEYS",
           "markdown_tables"]

#: ``[controller]`` key of ``type = "umodel-imc"`` -> the parameter it sets (a path of
#: dataclass fields from :class:`~umodel.control.imc.IMCConfig`)
IMC_KEYS: dict[str, tuple[str, ...]] = {
    "estimator": ("estimator",),
    "learning_rate": ("learning_rate",),
    "degree": ("degree",),
    "a0": ("a0", "kind"),
    "output_lags": ("a0", "output_lags"),
    "input_lags": ("a0", "input_lags"),
    "rbf_neurons": ("a0", "rbf_neurons"),
    "rbf_width": ("a0", "rbf_width"),
    "rls_p0": ("rls_p0",),
    "inverse": ("inverse",),
    "singular_remedy": ("newton", "remedy"),
    "newton_max_iter": ("newton", "max_iter"),
    "newton_tol": ("newton", "tol"),
    "newton_max_step": ("newton", "max_step"),
    "newton_restarts": ("newton", "restarts"),
    "newton_restart_cooldown": ("newton", "restart_cooldown"),
    "excitation_steps": ("excitation_steps",),
    "excitation_hold": ("excitation_hold",),
    "excitation_band": ("excitation_band",),
    "feedback_filter": ("feedback_filter",),
    "regressor_outputs": ("regressor_outputs",),
    "probe_after": ("probe_after",),
    "probe_amplitude": ("probe_amplitude",),
    "structure": ("structure",),
    "horizon": ("horizon", "horizon"),
    "move_weight": ("horizon", "move_weight"),
    "u_rate_max": ("horizon", "u_rate_max"),
    "horizon_moves": ("horizon", "moves"),
    "horizon_max_iter": ("horizon", "max_iter"),
    "supervisor": ("supervisor", "enabled"),
    "supervisor_after": ("supervisor", "after"),
    "supervisor_tolerance": ("supervisor", "tolerance"),
    "supervisor_steps": ("supervisor", "steps"),
    "supervisor_handover": ("supervisor", "handover"),
    "supervisor_handover_window": ("supervisor", "handover_window"),
    "supervisor_handover_chatter": ("supervisor", "handover_chatter"),
    "supervisor_handover_unreachable": ("supervisor", "handover_unreachable"),
    "supervisor_handover_held": ("supervisor", "handover_held"),
    "supervisor_handover_lags": ("supervisor", "handover_lags"),
}

#: ``[controller] type = "pid"`` keys and their documentation (the PID's own reader is
#: :func:`umodel.config.run._parse_controller`)
PID_KEYS: dict[str, str] = {
    "kp": "proportional gain, one number or one per channel (all of kp, ki, kd, or none: "
          "none = the tuned baseline)",
    "ki": "integral gain per sample",
    "kd": "derivative gain",
    "derivative_filter": "`N` of the derivative filter, pole at `1/(1+N)` [10]",
    "decouple": "a static decoupler, the inverse steady-state gain at mid-range [true]",
}

_OWNERS = {"IMCConfig": (), "A0Spec": ("a0",), "NewtonOptions": ("newton",),
           "HorizonOptions": ("horizon",), "SupervisorOptions": ("supervisor",)}
_CLASSES = {(): IMCConfig, ("a0",): A0Spec, ("newton",): NewtonOptions,
            ("horizon",): HorizonOptions, ("supervisor",): SupervisorOptions}


def _spec(path: tuple[str, ...]) -> ParamSpec:
    cls = _CLASSES[path[:-1]]
    for f in dataclasses.fields(cls):
        if f.name == path[-1]:
            return f.metadata["param"]
    raise KeyError(path)


def _default(path: tuple[str, ...], base=None):
    obj = base if base is not None else IMCConfig()
    for name in path:
        obj = getattr(obj, name)
    return obj


def key_of(name: str, table: str = "controller") -> str:
    """The key path of a parameter error's ``Owner.field`` (``NewtonOptions.remedy`` ->
    ``controller.singular_remedy``)."""
    owner, _, fname = name.partition(".")
    path = _OWNERS.get(owner, None)
    if path is not None:
        full = path + (fname,)
        for key, p in IMC_KEYS.items():
            if p == full:
                return f"{table}.{key}"
    return f"{table}.{fname or owner}"


def _read(t: Table, key: str, spec: ParamSpec, default):
    if spec.kind is tuple:         # one number for every input, or one per input
        v = t.raw(key)
        if isinstance(v, (int, float)) and not isinstance(v, bool):
            return (get_float(t, key, min_value=0.0, strict_min=True),)
        return tuple(float(x) for x in get_vector(t, key))
    if spec.choices is not None:
        return get_str(t, key, default=default, choices=list(spec.choices))
    if spec.kind is bool:
        return get_bool(t, key, default=default)
    if spec.kind is int:
        return get_int(t, key, default=default, min_value=spec.min, max_value=spec.max)
    if spec.kind is float:
        if spec.strict_min:
            return get_float(t, key, default=default, min_value=spec.min, strict_min=True,
                             max_value=spec.max)
        return get_float(t, key, default=default, min_value=spec.min, max_value=spec.max)
    return get_str(t, key, default=default)


def read_imc(t: Table, base: IMCConfig) -> IMCConfig:
    """The ``[controller]`` keys of a U-model IMC over ``base`` (the plant's defaults).

    A key that is absent keeps ``base``'s value; ``learning_rate`` absent with an
    estimator other than ``base``'s takes that estimator's default.
    """
    values: dict[tuple[str, ...], object] = {}
    for key, path in IMC_KEYS.items():
        if key in t:
            values[path] = _read(t, key, _spec(path), None)
        else:
            t.raw(key, None)                           # read: not an unknown key
    est = values.get(("estimator",), base.estimator)
    if ("learning_rate",) not in values:
        values[("learning_rate",)] = (base.learning_rate if est == base.estimator
                                      else DEFAULT_RATES[est])
    try:
        groups: dict[tuple[str, ...], dict] = {k: {} for k in _CLASSES}
        for path, v in values.items():
            groups[path[:-1]][path[-1]] = v
        nested = {name[0]: dataclasses.replace(getattr(base, name[0]), **groups[name])
                  for name in _CLASSES if name}
        return dataclasses.replace(base, **nested, **groups[()])
    except ParameterError as exc:
        raise ConfigError(key_of(exc.name, t.path or "controller"), exc.detail) from None


def markdown_table() -> str:
    """The key table of ``[controller] type = "umodel-imc"`` (docs/configuration.md)."""
    rows = ["| key | default | allowed | meaning |", "|---|---|---|---|"]
    for key, path in IMC_KEYS.items():
        spec = _spec(path)
        d = _default(path)
        if key == "learning_rate":
            shown = "per estimator"
        elif d is None:
            shown = "auto" if key == "excitation_steps" else "none"
        elif isinstance(d, bool):
            shown = str(d).lower()
        elif isinstance(d, str):
            shown = f"`{d}`"
        else:
            shown = f"{d:g}"
        allowed = ("`true`, `false`" if spec.kind is bool else "numbers > 0"
                   if spec.kind is tuple else spec.bounds_text())
        rows.append(f"| `{key}` | {shown} | {allowed} | {spec.doc} |")
    return "\n".join(rows)


# ------------------------------------------------------- [plant] and [reference]
@dataclass(frozen=True)
class Key:
    """One key of a ``[plant]`` or ``[reference]`` table.

    Parameters
    ----------
    name : str
        The key.
    spec : ParamSpec
        Its type, bounds and one line of documentation; ``kind`` ``np.ndarray`` is a list
        of numbers, ``dict`` a table, ``None`` a value the parser reads itself (a
        matrix, a list of names: ``form`` says what).
    default : object
        The value when the key is absent; ``MISSING``: the key is required.
    form : str, optional
        The allowed values, for the docs, when the bounds do not say it.
    shown : str, optional
        The default as the docs show it, when it is not the plain value.
    sets : str, optional
        ``Owner.field`` of the library parameter the key sets (``"ArmParams.l1"``): a
        :class:`~umodel.errors.ParameterError` of that name is reported on this key
        (:func:`path_of`).
    checked : bool
        The reader checks the bounds (else the library does, and its error is named for
        this key through ``sets``).
    convert : callable, optional
        Turns the value read into the parameter's (degrees to radians).
    """

    name: str
    spec: ParamSpec
    default: Any = MISSING
    form: str | None = None
    shown: str | None = None
    sets: str | None = None
    checked: bool = True
    convert: Callable | None = None


def key(name: str, default: Any = MISSING, *, doc: str, kind: type | None = None,
        min: float | None = None, max: float | None = None, strict_min: bool = False,
        choices=None, form: str | None = None, shown: str | None = None,
        sets: str | None = None) -> Key:
    """A :class:`Key` that declares its own type, bounds and documentation."""
    if kind is None and default is not MISSING and default is not None:
        kind = type(default)
    spec = ParamSpec(kind, doc, min, max, strict_min,
                     tuple(choices) if choices is not None else None, default is None)
    return Key(name, spec, default, form=form, shown=shown, sets=sets)


def field_key(cls, field: str, name: str | None = None, *, checked: bool = True,
              degrees: bool = False, doc: str | None = None) -> Key:
    """The :class:`Key` of a field of dataclass ``cls`` declared with
    :func:`~umodel.params.param`: its type, default, bounds and doc are the field's.

    ``degrees``: the key is the field (in radians) in degrees, bounds and default
    converted. ``doc`` replaces the field's documentation in the table.
    """
    spec = next(f.metadata["param"] for f in dataclasses.fields(cls) if f.name == field)
    default = next(f.default for f in dataclasses.fields(cls) if f.name == field)
    convert = None
    if degrees:
        conv = (lambda v: None if v is None else float(np.degrees(v)))
        spec = dataclasses.replace(spec, min=conv(spec.min), max=conv(spec.max))
        default, convert = conv(default), math.radians
    if doc is not None:
        spec = dataclasses.replace(spec, doc=doc)
    return Key(name or field, spec, default, sets=f"{cls.__name__}.{field}",
               checked=checked, convert=convert)


#: ``[plant] type`` -> its keys (besides ``type`` and the keys of every plant)
PLANT_KEYS: dict[str, tuple[Key, ...]] = {}
#: ``[reference] type`` -> its keys (besides ``type``)
REFERENCE_KEYS: dict[str, tuple[Key, ...]] = {}


def read(t: Table, k: Key, length: int | None = None, default: Any = MISSING):
    """The value of key ``k`` in table ``t``, checked as its declaration says (the
    messages are those of :mod:`umodel.config.schema`: ``plant.dt: expected a number >=
    1e-06, got 0.0``). ``length``: the length a list of numbers must have; ``default``
    replaces the declared one (a default that depends on the plant)."""
    spec = k.spec
    if default is MISSING:
        default = k.default
    kw = {} if default is MISSING else {"default": default}
    bounds = k.checked
    if spec.kind is np.ndarray:
        v = get_vector(t, k.name, length=length, **kw)
    elif spec.kind is dict:
        v = get_table(t, k.name, **kw)
    elif spec.choices is not None:
        v = get_str(t, k.name, choices=list(spec.choices), **kw)
    elif spec.kind is bool:
        v = get_bool(t, k.name, **kw)
    elif spec.kind is int:
        v = get_int(t, k.name, min_value=spec.min if bounds else None,
                    **({"max_value": spec.max} if bounds and spec.max is not None else {}),
                    **kw)
    elif spec.kind is float:
        v = get_float(t, k.name, min_value=spec.min if bounds else None,
                      max_value=spec.max if bounds else None,
                      strict_min=spec.strict_min and bounds, **kw)
    elif spec.kind is str:
        v = get_str(t, k.name, **kw)
    else:
        raise TypeError(f"key {k.name!r}: read {spec.kind} in its parser")
    if k.convert is not None and k.name in t:
        v = k.convert(v)
    return v


def path_of(name: str, keys, table: str = "plant") -> str:
    """The key path of a library :class:`~umodel.errors.ParameterError` named ``name``:
    the key of ``keys`` whose ``sets`` it names (``ArmParams.q1_limit`` ->
    ``plant.q1_limit_deg``; ``FMUPlant.outputs[1]`` -> ``plant.outputs[1]``), else the
    field under the table (``RobotArm.dt`` -> ``plant.dt``)."""
    best = None
    for k in keys:
        s = k.sets
        if s and (name == s or name.startswith((s + ".", s + "["))):
            if best is None or len(s) > len(best.sets):
                best = k
    if best is not None:
        return f"{table}.{best.name}{name[len(best.sets):]}"
    return f"{table}.{name.partition('.')[2] or name}"


def _shown(k: Key) -> str:
    if k.shown is not None:
        return k.shown
    d = k.default
    if d is MISSING:
        return "required"
    if d is None:
        return "none"
    if isinstance(d, bool):
        return str(d).lower()
    if isinstance(d, str):
        return f"`{d}`"
    if isinstance(d, (int, float)):
        return f"{d:g}"
    return f"`{d}`"


def _allowed(k: Key) -> str:
    spec = k.spec
    if k.form is not None:
        return k.form
    if spec.kind is bool:
        return "`true`, `false`"
    if spec.choices is None and spec.kind is str:
        return "a string"
    text = spec.bounds_text()
    if spec.kind is int and not spec.choices:
        return "an integer" if text == "any" else f"an integer {text}"
    return "a number" if text == "any" else text


def keys_table(keys) -> str:
    """The markdown table of a ``[plant]`` or ``[reference]`` type's keys."""
    rows = ["| key | default | allowed | meaning |", "|---|---|---|---|"]
    for k in keys:
        doc = k.spec.doc.replace("|", "\\|")          # a | inside a cell ends the cell
        rows.append(f"| `{k.name}` | {_shown(k)} | {_allowed(k)} | {doc} |")
    return "\n".join(rows)


def markdown_tables() -> dict[str, str]:
    """Every generated table of docs/configuration.md by its marker name:
    ``controller``, ``plant`` (the keys of every plant), ``plant.<type>``,
    ``reference.<type>``."""
    from . import run  # noqa: F401 - registers the built-in types (umodel.config)
    from .run import COMMON_PLANT_KEYS
    out = {"controller": markdown_table(), "plant": keys_table(COMMON_PLANT_KEYS)}
    out.update({f"plant.{t}": keys_table(k) for t, k in sorted(PLANT_KEYS.items())})
    out.update({f"reference.{t}": keys_table(k) for t, k in sorted(REFERENCE_KEYS.items())})
    return out
