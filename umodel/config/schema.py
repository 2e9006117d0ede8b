"""Checking TOML tables at the edge: every error names its key path (docs/contract.md section 3).

Each helper takes the table, the key and the dotted path of the table, and either returns a
clean Python/NumPy value or raises :class:`~umodel.errors.ConfigError` with a message such
as ``plant.b[0]: expected a 2x2 matrix, got 2x3``.
"""

from __future__ import annotations

import difflib
import math
from typing import Any, Iterable

import numpy as np

from ..errors import ConfigError, numbers

__all__ = ["Table", "join", "get_int", "get_float", "get_str", "get_bool",
           "get_vector", "get_matrix", "get_matrix_list", "get_table", "describe",
           "check_depth", "did_you_mean", "MAX_MAGNITUDE", "MAX_DEPTH", "MAX_INT"]

_MISSING = object()

#: largest magnitude of any number in a configuration (docs/contract.md section 3): no
#: quantity of a control loop is near it, and the squares and products of numbers below
#: it (noise power, polynomial terms, energies) stay far from the float range (1.8e308)
MAX_MAGNITUDE = 1e100

#: deepest nesting of tables and lists a configuration may have (a run configuration
#: needs 4: a list of matrices inside ``[plant]``; a sweep's ``[grid]`` adds a few)
MAX_DEPTH = 16


def closest(word: str, candidates: Iterable[str]) -> str | None:
    """The candidate close enough to ``word`` to be a misspelling of it, or None."""
    close = difflib.get_close_matches(str(word), [str(c) for c in candidates], n=1,
                                      cutoff=0.75)
    return close[0] if close else None


def did_you_mean(word: str, candidates: Iterable[str]) -> str:
    """`` (did you mean 'steps'?)`` when a candidate is close to ``word``, else ``""``."""
    close = closest(word, candidates)
    return f" (did you mean {close!r}?)" if close else ""


def check_depth(data: Any, path: str = "", limit: int = MAX_DEPTH) -> None:
    """Raise :class:`ConfigError` at the first value nested deeper than ``limit`` tables
    and lists (iteratively: a deep value cannot exhaust the interpreter's stack)."""
    stack = [(data, path, 0)]
    while stack:
        value, where, depth = stack.pop()
        if isinstance(value, (dict, list)) and depth >= limit:
            raise ConfigError(where, f"nested more than {limit} tables or lists deep")
        if isinstance(value, dict):
            stack.extend((v, join(where, str(k)), depth + 1) for k, v in value.items())
        elif isinstance(value, list):
            stack.extend((v, join(where, i), depth + 1) for i, v in enumerate(value))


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
                # a typo'd key is what is usually there instead: name it
                spare = [k for k in self.data if k not in self._used]
                typo = closest(key, spare)
                raise ConfigError(join(self.path, key), "missing required key" + (
                    f" ({typo!r} is there: a misspelling of {key!r}?)" if typo else ""))
            return default
        return self.data[key]

    def key(self, key) -> str:
        return join(self.path, key)

    def finish(self, allowed: Iterable[str] | None = None):
        """Raise for any key that was never read (or is not in ``allowed``)."""
        allowed = set(allowed) if allowed is not None else self._used
        extra = [k for k in self.data if k not in allowed]
        if extra:
            hint = did_you_mean(extra[0], allowed)
            if not hint and allowed:
                hint = f" (expected one of: {', '.join(sorted(allowed))})"
            raise ConfigError(join(self.path, extra[0]), "unknown key" + hint)


def _number(value, path, integer=False):
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ConfigError(path, f"expected {'an integer' if integer else 'a number'}, "
                                f"got {describe(value)}")
    if integer and not isinstance(value, int):
        # TOML tells 3000 from 3000.0: a float where the contract says int is a wrong type
        hint = (f" (write {int(value)}, without the decimal point)"
                if isinstance(value, float) and value.is_integer() else "")
        raise ConfigError(path, f"expected an integer, got {describe(value)}{hint}")
    if isinstance(value, float) and not math.isfinite(value):
        raise ConfigError(path, f"expected a finite number, got {value!r}")
    if not integer and abs(value) > MAX_MAGNITUDE:
        # an integer literal past the float range (``1`` and 400 zeros) ends here too,
        # before ``float()`` could overflow
        raise ConfigError(path, f"expected a number of magnitude <= {MAX_MAGNITUDE:g}, "
                                f"got {_short(value)}")
    return value


def _short(value) -> str:
    """A number for a message: a huge integer as its size, not its 400 digits."""
    if isinstance(value, int) and abs(value) >= 10 ** 18:
        return f"an integer of {len(str(abs(value)))} digits"
    return f"{value!r}"


#: largest integer any key takes unless it says less (the int64 range of compiled code)
MAX_INT = 2 ** 63 - 1


def get_int(t: Table, key, default=_MISSING, min_value=None, max_value=MAX_INT):
    v = t.raw(key, default)
    if v is default and default is not _MISSING:
        return v
    v = _number(v, t.key(key), integer=True)
    if min_value is not None and v < min_value:
        raise ConfigError(t.key(key), f"expected an integer >= {min_value}, got {_short(v)}")
    if max_value is not None and v > max_value:
        raise ConfigError(t.key(key), f"expected an integer <= {max_value}, got {_short(v)}")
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
        raise ConfigError(path, f"expected a list of {numbers(length)}, got {out.size}")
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
            raise ConfigError(join(path, i), f"expected at least {numbers(min_length)}, got "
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
