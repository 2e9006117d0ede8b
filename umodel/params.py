"""Parameters declared once: each dataclass field carries its type, default, bounds and
documentation (:func:`param`), and every reader of it (the checks of the dataclass, the
TOML reader, the documentation's key tables, the error messages) takes them from there.

>>> from dataclasses import dataclass
>>> @dataclass(frozen=True)
... class Filter:
...     alpha: float = param(0.1, doc="filter gain", min=0.0, strict_min=True, max=1.0)
...     def __post_init__(self):
...         check_fields(self)
>>> Filter(alpha=2.0)
Traceback (most recent call last):
...
umodel.errors.ParameterError: Filter.alpha: expected a number <= 1, got 2.0
"""

from __future__ import annotations

import math
from dataclasses import MISSING, dataclass, field, fields
from typing import Any

from .errors import ParameterError

__all__ = ["param", "ParamSpec", "spec_of", "check_fields", "check_value", "MAX_STEPS",
           "MAX_LAGS", "MAX_RBF_NEURONS", "MAX_NEWTON_ITER", "MAX_PHYSICAL"]

#: upper bounds that keep a run's memory and time sane (docs/contract.md, bounds):
#: samples of one run (steps, every hold, start-up and probing counts) ...
MAX_STEPS = 1_000_000
#: ... past outputs / inputs in the ``A_0`` regressor ...
MAX_LAGS = 100
#: ... RBF neurons of ``A_0`` ...
MAX_RBF_NEURONS = 1000
#: ... and Newton iterations per sample
MAX_NEWTON_ITER = 1000
#: largest value of a physical parameter of a plant model (SI units): far past any bench
#: rig, and small enough that inertias and energies (products of four parameters) stay
#: finite
MAX_PHYSICAL = 1e6


@dataclass(frozen=True)
class ParamSpec:
    """What a parameter is: its type, bounds, choices and one line of documentation."""

    kind: type | None
    doc: str
    min: float | None = None
    max: float | None = None
    strict_min: bool = False
    choices: tuple | None = None
    optional: bool = False
    """``None`` is a valid value (meaning: chosen automatically; the doc says how)."""

    def bounds_text(self) -> str:
        """``> 0``, ``1 - 12``, ``one of 'a', 'b'`` ... for messages and tables."""
        if self.choices:
            return ", ".join(f"`{c}`" for c in self.choices)
        lo = None if self.min is None else f"{'>' if self.strict_min else '>='} {self.min:g}"
        hi = None if self.max is None else f"<= {self.max:g}"
        return " and ".join(x for x in (lo, hi) if x) or "any"


def param(default: Any = MISSING, *, doc: str, kind: type | None = None,
          min: float | None = None, max: float | None = None, strict_min: bool = False,
          choices=None, optional: bool = False, default_factory: Any = MISSING):
    """A dataclass field with its :class:`ParamSpec` in the field's metadata."""
    if kind is None and default is not MISSING and default is not None:
        kind = type(default)
    spec = ParamSpec(kind, doc, min, max, strict_min,
                     tuple(choices) if choices is not None else None, optional)
    if default_factory is not MISSING:
        return field(default_factory=default_factory, metadata={"param": spec})
    return field(default=default, metadata={"param": spec})


def spec_of(cls, name: str) -> ParamSpec | None:
    """The :class:`ParamSpec` of field ``name`` of dataclass ``cls`` (None if it has none)."""
    for f in fields(cls):
        if f.name == name:
            return f.metadata.get("param")
    raise KeyError(name)


def check_value(spec: ParamSpec, value, name: str):
    """``value`` checked against ``spec``; :class:`ParameterError` naming ``name``."""
    if value is None:
        if spec.optional:
            return value
        raise ParameterError(name, "expected a value, got None")
    if spec.choices is not None:
        if value not in spec.choices:
            raise ParameterError(name, f"expected one of {', '.join(map(repr, spec.choices))}, "
                                       f"got {value!r}")
        return value
    if spec.kind is bool:
        if not isinstance(value, bool):
            raise ParameterError(name, f"expected true or false, got {value!r}")
        return value
    if spec.kind in (int, float):
        integer = spec.kind is int
        if isinstance(value, bool) or not isinstance(value, (int, float)) or (
                integer and not float(value).is_integer()):
            raise ParameterError(name, f"expected {'an integer' if integer else 'a number'}, "
                                       f"got {value!r}")
        if not math.isfinite(value):
            raise ParameterError(name, f"expected a finite number, got {value!r}")
        what = "an integer" if integer else "a number"
        if spec.min is not None and (value <= spec.min if spec.strict_min else value < spec.min):
            raise ParameterError(name, f"expected {what} {'>' if spec.strict_min else '>='} "
                                       f"{spec.min:g}, got {value!r}")
        if spec.max is not None and value > spec.max:
            raise ParameterError(name, f"expected {what} <= {spec.max:g}, got {value!r}")
        return value
    if spec.kind is str and not isinstance(value, str):
        raise ParameterError(name, f"expected a string, got {value!r}")
    return value


def check_fields(obj) -> None:
    """Check every field of dataclass instance ``obj`` that has a :class:`ParamSpec`."""
    owner = type(obj).__name__
    for f in fields(obj):
        spec = f.metadata.get("param")
        if spec is not None:
            check_value(spec, getattr(obj, f.name), f"{owner}.{f.name}")
