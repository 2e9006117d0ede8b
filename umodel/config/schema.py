"""Checking TOML tables at the edge: every error names its key path (docs/contract.md section 3).

Each helper takes the table, the key and the dotted path of the table, and either returns a
clean Python/NumPy value or raises :class:`~umodel.errors.ConfigError` with a message such
as ``plant.b[0]: expected a 2x2 matrix, got 2x3``.
"""

from __future__ import annotations

import math
from typing import Any, Iterable

import numpy as np

from ..errors import ConfigError

__all__ = ["Table", "join", "get_int", "get_float", "get_str", "get_bool",
           "get_vector", "get_matrix", "get_matrix_list", "get_table", "describe"]

_MISSING = object()


def join(path: str, key: str | int) -> str:
    """``join("plant", "b") == "plant.b"``, ``join("plant.b", 0) == "plant.b[0]"``."""
    if isinstance(key, int):
        return f"{path}[{key}]"
    return f"{path}.{key}" if path else key


def describe(value: Any) -> str:
    """Short description of a value's type for messages."""
    if isinstance(value, bool):
        return f"boolean {str(value).lower()}"
    if isinstance(value, (int, float)):
        return f"number {value!r}"
    if isinstance(value, str):
        return f"string {value!r}"
    if isinstance(value, dict):
        return "a table"
    if isinstance(value, list):
        return f"a list of length {len(value)}"
    return type(value).__name__


class Table:
    """A TOML table with its path, which records the keys read so that leftovers are errors."""

    def __init__(self, data: Any, path: str):
        if not isinstance(data, dict):
            raise ConfigError(path, f"expected a table, got {describe(data)}")
        self.data, self.path, self._used = data, path, set()

    def __contains__(self, key):
        return key in self.data

    def raw(self, key, default=_MISSING):
        self._used.add(key)
        if key not in self.data:
            if default is _MISSING:
                raise ConfigError(join(self.path, key), "missing required key")
            return default
        return self.data[key]

    def key(self, key) -> str:
        return join(self.path, key)

    def finish(self, allowed: Iterable[str] | None = None):
        """Raise for any key that was never read (or is not in ``allowed``)."""
        allowed = set(allowed) if allowed is not None else self._used
        extra = [k for k in self.data if k not in allowed]
        if extra:
            raise ConfigError(join(self.path, extra[0]),
                              "unknown key" + (f" (expected one of: {', '.join(sorted(allowed))})"
                                               if allowed else ""))


def _number(value, path, integer=False):
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ConfigError(path, f"expected {'an integer' if integer else 'a number'}, "
                                f"got {describe(value)}")
    if integer and not isinstance(value, int):
        # TOML tells 3000 from 3000.0: a float where the contract says int is a wrong type
        hint = (f" (write {int(value)}, without the decimal point)"
                if isinstance(value, float) and value.is_integer() else "")
        raise ConfigError(path, f"expected an integer, got {describe(value)}{hint}")
    if not math.isfinite(value):
        raise ConfigError(path, f"expected a finite number, got {value!r}")
    return value


def get_int(t: Table, key, default=_MISSING, min_value=None, max_value=None):
    v = t.raw(key, default)
    if v is default and default is not _MISSING:
        return v
    v = _number(v, t.key(key), integer=True)
    if min_value is not None and v < min_value:
        raise ConfigError(t.key(key), f"expected an integer >= {min_value}, got {v}")
    if max_value is not None and v > max_value:
        raise ConfigError(t.key(key), f"expected an integer <= {max_value}, got {v}")
    return int(v)


def get_float(t: Table, key, default=_MISSING, min_value=None, max_value=None,
              strict_min=False):
    v = t.raw(key, default)
    if v is default and default is not _MISSING:
        return v
    v = float(_number(v, t.key(key)))
    if min_value is not None and (v <= min_value if strict_min else v < min_value):
        raise ConfigError(t.key(key), f"expected a number {'>' if strict_min else '>='} "
                                      f"{min_value}, got {v}")
    if max_value is not None and v > max_value:
        raise ConfigError(t.key(key), f"expected a number <= {max_value}, got {v}")
    return v


def get_str(t: Table, key, default=_MISSING, choices=None):
    v = t.raw(key, default)
    if v is default and default is not _MISSING:
        return v
    if not isinstance(v, str):
        raise ConfigError(t.key(key), f"expected a string, got {describe(v)}")
    if choices is not None and v not in choices:
        raise ConfigError(t.key(key), f"expected one of {', '.join(map(repr, choices))}, "
                                      f"got {v!r}")
    return v


def get_bool(t: Table, key, default=_MISSING):
    v = t.raw(key, default)
    if v is default and default is not _MISSING:
        return v
    if not isinstance(v, bool):
        raise ConfigError(t.key(key), f"expected true or false, got {describe(v)}")
    return v


def _vector(v, path, length=None):
    if isinstance(v, (int, float)) and not isinstance(v, bool):
        raise ConfigError(path, f"expected a list of numbers, got {describe(v)}")
    if not isinstance(v, list):
        raise ConfigError(path, f"expected a list of numbers, got {describe(v)}")
    out = np.array([_number(x, join(path, i)) for i, x in enumerate(v)], float)
    if length is not None and out.size != length:
        raise ConfigError(path, f"expected a list of {length} numbers, got {out.size}")
    if out.size == 0:
        raise ConfigError(path, "expected a non-empty list of numbers")
    return out


def get_vector(t: Table, key, length=None, default=_MISSING):
    v = t.raw(key, default)
    if v is default and default is not _MISSING:
        return v
    return _vector(v, t.key(key), length)


def _matrix(v, path, shape=None):
    if not isinstance(v, list) or not v or not all(isinstance(r, list) for r in v):
        raise ConfigError(path, "expected a matrix (a list of rows)"
                          + (" of shape " + "x".join("N" if s is None else str(s) for s in shape)
                             if shape else "")
                          + f", got {describe(v)}")
    rows = [_vector(r, join(path, i)) for i, r in enumerate(v)]
    widths = {r.size for r in rows}
    if len(widths) != 1:
        raise ConfigError(path, "expected a matrix, got rows of different lengths "
                                f"{[r.size for r in rows]}")
    M = np.vstack(rows)
    if shape is not None:
        want = tuple(s if s is not None else M.shape[k] for k, s in enumerate(shape))
        if M.shape != want:
            raise ConfigError(path, f"expected a {want[0]}x{want[1]} matrix, got "
                                    f"{M.shape[0]}x{M.shape[1]}")
    return M


def get_padded_rows(t: Table, key, rows: int, min_length: int = 1):
    """``rows`` lists of numbers, each of its own length (at least ``min_length``), as a
    matrix padded on the right with zeros (one polynomial's coefficients per row)."""
    v = t.raw(key)
    path = t.key(key)
    if not isinstance(v, list) or not all(isinstance(r, list) for r in v):
        raise ConfigError(path, f"expected a list of {rows} lists of numbers, got "
                                f"{describe(v)}")
    if len(v) != rows:
        raise ConfigError(path, f"expected {rows} lists (one per input), got {len(v)}")
    vecs = [_vector(r, join(path, i)) for i, r in enumerate(v)]
    for i, r in enumerate(vecs):
        if r.size < min_length:
            raise ConfigError(join(path, i), f"expected at least {min_length} numbers, got "
                                             f"{r.size}")
    out = np.zeros((rows, max(r.size for r in vecs)))
    for i, r in enumerate(vecs):
        out[i, :r.size] = r
    return out


def get_matrix(t: Table, key, shape=None, default=_MISSING):
    v = t.raw(key, default)
    if v is default and default is not _MISSING:
        return v
    return _matrix(v, t.key(key), shape)


def get_matrix_list(t: Table, key, shape=None, default=_MISSING, allow_empty=False):
    """A list of matrices of one shape (``shape`` entries may be ``None`` = any)."""
    v = t.raw(key, default)
    if v is default and default is not _MISSING:
        return v
    path = t.key(key)
    if not isinstance(v, list):
        raise ConfigError(path, f"expected a list of matrices, got {describe(v)}")
    if not v and not allow_empty:
        raise ConfigError(path, "expected a non-empty list of matrices")
    mats = []
    for i, item in enumerate(v):
        mats.append(_matrix(item, join(path, i), shape))
        if shape is None or None in shape:
            shape = mats[0].shape
    return mats


def get_table(t: Table, key, default=_MISSING) -> Table | None:
    v = t.raw(key, default)
    if v is default and default is not _MISSING:
        return v
    return Table(v, t.key(key))
