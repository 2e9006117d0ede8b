"""Sweep files: a ``[base]`` run configuration and a ``[grid]`` of dotted paths into it.

A sweep file (docs/contract.md section 4) is::

    [base]                       # a whole run configuration, as for ``umodel simulate``
    steps = 3000
    [base.plant]
    type = "heat-exchanger"
    ...
    [grid]                       # dotted paths into [base]; the runs are the product
    "controller.learning_rate" = [0.1, 0.5, 1.0]
    "plant.noise_snr_db" = [10, 20]
    seed = [0, 1, 2]

:func:`load_sweep` reads and checks such a file into a :class:`SweepSpec`;
:func:`expand` turns it into the list of :class:`PlannedRun` (Cartesian product, the last
grid key varying fastest), each checked by :func:`~umodel.config.parse_config` before
anything runs, so that a bad value is reported as ``grid."controller.learning_rate"[2]: ...``
and nothing is left behind. Each run is identified by :func:`run_hash`, a hash of its full
configuration, which is what lets an interrupted sweep resume.
"""

from __future__ import annotations

import copy
import hashlib
import itertools
import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from ..config import parse_config
from ..config.schema import describe
from ..errors import ConfigError

__all__ = ["SweepSpec", "PlannedRun", "load_sweep", "parse_sweep", "expand", "run_hash",
           "grid_key", "set_path", "MAX_RUNS", "MAX_RUNS_LIMIT"]

#: runs a sweep may have unless ``--max-runs`` allows more (docs/sweeps.md)
MAX_RUNS = 100_000
#: the most ``--max-runs`` may allow (each planned run holds its configuration in memory)
MAX_RUNS_LIMIT = 10_000_000


@dataclass(frozen=True)
class SweepSpec:
    """A checked sweep file."""

    base: dict
    """The base run configuration (raw TOML data, checked by ``parse_config``)."""
    axes: tuple
    """``((path, (v0, v1, ...)), ...)``: grid paths in file order and their values."""

    @property
    def identity(self) -> str:
        """A 16-hex-digit hash of the base configuration and the grid's paths (not their
        values): what a result table records so that only the same sweep, perhaps with
        more values on its axes, resumes from it."""
        from ..config.run import CONFIG_DIR_KEY
        base = {k: v for k, v in self.base.items() if k != CONFIG_DIR_KEY}
        text = json.dumps({"base": base, "paths": sorted(p for p, _ in self.axes)},
                          sort_keys=True, separators=(",", ":"), default=str)
        return hashlib.sha256(text.encode()).hexdigest()[:16]

    @property
    def size(self) -> int:
        """Number of runs (product of the axis lengths; 1 for an empty grid)."""
        n = 1
        for _, values in self.axes:
            n *= len(values)
        return n


@dataclass(frozen=True)
class PlannedRun:
    """One run of a sweep."""

    index: int
    """Position in the Cartesian product (the last grid key varies fastest)."""
    run_id: str
    """:func:`run_hash` of ``data``."""
    params: dict
    """``{grid path: value}`` of this run."""
    data: dict
    """The full run configuration (raw TOML data) after applying ``params`` to the base."""


def grid_key(path: str) -> str:
    """How a grid path is named in messages: ``seed`` -> ``grid.seed``,
    ``controller.learning_rate`` -> ``grid."controller.learning_rate"`` (TOML quoting)."""
    if path.replace("_", "").replace("-", "").isalnum():
        return f"grid.{path}"
    return f"grid.{json.dumps(path)}"


def run_hash(data: dict) -> str:
    """A 16-hex-digit SHA-256 of a run configuration in canonical JSON (sorted keys).

    Two runs with the same hash have the same configuration and hence, by the seeding of
    :func:`~umodel.config.build`, the same result.
    """
    from ..config.run import CONFIG_DIR_KEY
    # the folder relative paths resolve against is where the file lies, not what it says
    data = {k: v for k, v in data.items() if k != CONFIG_DIR_KEY}
    text = json.dumps(data, sort_keys=True, separators=(",", ":"), default=str)
    return hashlib.sha256(text.encode()).hexdigest()[:16]


def set_path(data: dict, path: str, value: Any) -> None:
    """Set ``data[a][b][c] = value`` for ``path = "a.b.c"``, making missing tables.

    Raises :class:`ConfigError` (named for the grid key) when a prefix of the path is a
    value, not a table, in ``data``.
    """
    parts = path.split(".")
    node = data
    for i, part in enumerate(parts[:-1]):
        nxt = node.get(part)
        if nxt is None:
            nxt = node[part] = {}
        elif not isinstance(nxt, dict):
            prefix = ".".join(parts[:i + 1])
            raise ConfigError(grid_key(path), f"base.{prefix} is {describe(nxt)}, not a table")
        node = nxt
    node[parts[-1]] = value


# ----------------------------------------------------------------- loading
def load_sweep(path: str | Path) -> SweepSpec:
    """Read and check a sweep file (``[base]`` and ``[grid]``)."""
    from ..config.run import CONFIG_DIR_KEY, read_toml
    data = read_toml(path)
    if isinstance(data.get("base"), dict):
        # relative paths of the base (a plant's factory module, an FMU, a reference file)
        # resolve against the sweep file's folder, in every worker
        data["base"][CONFIG_DIR_KEY] = str(Path(path).resolve().parent)
    return parse_sweep(data)


def parse_sweep(data: dict) -> SweepSpec:
    """Check the structure of a sweep given as a dict, and its base configuration.

    The grid may use quoted dotted keys (``"plant.noise_snr_db" = [...]``) or nested
    tables (``[grid.plant]`` / unquoted ``plant.noise_snr_db = [...]``); both give the
    same path. Every value must be a non-empty list without repeated values.
    """
    from ..config.schema import check_depth
    check_depth(data)
    extra = [k for k in data if k not in ("base", "grid")]
    if extra:
        raise ConfigError(extra[0], "unknown key (a sweep file holds [base] and [grid])")
    if "base" not in data:
        raise ConfigError("base", "missing required table (the base run configuration)")
    base = data["base"]
    if not isinstance(base, dict):
        raise ConfigError("base", f"expected a table, got {describe(base)}")
    try:
        parse_config(copy.deepcopy(base))
    except ConfigError as exc:
        raise ConfigError(f"base.{exc.path}" if exc.path else "base", exc.detail) from None
    grid = data.get("grid", {})
    if not isinstance(grid, dict):
        raise ConfigError("grid", f"expected a table, got {describe(grid)}")
    axes = []
    given = {}
    for path, values in _flatten(grid):
        key = grid_key(path)
        # "plant.noise_snr_db" = [...] beside [grid.plant] noise_snr_db = [...]: one path
        # given twice would make every run a duplicate of another
        if path in given:
            raise ConfigError(key, "given twice (as a quoted dotted key and through a "
                                   "nested table); give each path once")
        given[path] = True
        if not isinstance(values, list) or not values:
            raise ConfigError(key, f"expected a non-empty list of values, got "
                                   f"{describe(values)}")
        if len(values) > MAX_RUNS_LIMIT:
            raise ConfigError(key, f"expected at most {MAX_RUNS_LIMIT} values, got "
                                   f"{len(values)}")
        seen = {}
        for i, v in enumerate(values):
            canon = json.dumps(v, sort_keys=True, default=str)
            if canon in seen:
                raise ConfigError(f"{key}[{i}]", f"repeats {key}[{seen[canon]}] = {v!r}")
            seen[canon] = i
        axes.append((path, tuple(values)))
    return SweepSpec(base=base, axes=tuple(axes))


def _flatten(table: dict, prefix: str = ""):
    for k, v in table.items():
        path = f"{prefix}.{k}" if prefix else k
        if isinstance(v, dict):
            yield from _flatten(v, path)
        else:
            yield path, v


# --------------------------------------------------------------- expansion
def expand(spec: SweepSpec, validate: bool = True,
           max_runs: int = MAX_RUNS) -> list[PlannedRun]:
    """The runs of a sweep, each configuration checked (``validate``) before any runs.

    Raises
    ------
    ConfigError
        ``grid`` when the sweep has more than ``max_runs`` runs (checked before any
        run is made); for the first bad run, named for the grid value that made it
        bad, e.g. ``grid."controller.learning_rate"[2]: expected a number > 0, got
        -1.0``; an error at a key the grid does not set names the run's grid values.
    """
    if spec.size > max_runs:
        shape = " x ".join(str(len(v)) for _, v in spec.axes)
        raise ConfigError("grid", f"{shape} = {spec.size} runs, more than {max_runs}: "
                                  f"give --max-runs {spec.size} to run them all"
                          if spec.size <= MAX_RUNS_LIMIT else
                          f"{shape} = {spec.size} runs, more than the {MAX_RUNS_LIMIT} a "
                          f"sweep may have: split it")
    paths = [p for p, _ in spec.axes]
    value_lists = [v for _, v in spec.axes]
    runs, ids = [], {}
    for index, choice in enumerate(itertools.product(*(range(len(v)) for v in value_lists))):
        data = copy.deepcopy(spec.base)
        params = {}
        for path, values, i in zip(paths, value_lists, choice):
            value = copy.deepcopy(values[i])
            set_path(data, path, value)
            params[path] = value
        if validate:
            _check(data, paths, value_lists, choice)
        rid = run_hash(data)
        if rid in ids:
            raise ConfigError(grid_key(paths[0]) if paths else "grid",
                              f"runs {ids[rid]} and {index} have the same configuration")
        ids[rid] = index
        runs.append(PlannedRun(index, rid, params, data))
    return runs


def _check(data, paths, value_lists, choice):
    try:
        parse_config(copy.deepcopy(data))
    except ConfigError as exc:
        err = exc.path or ""
        hits = [k for k, p in enumerate(paths)
                if err == p or err.startswith(p + ".") or err.startswith(p + "[")]
        if hits:
            k = max(hits, key=lambda j: len(paths[j]))
            raise ConfigError(f"{grid_key(paths[k])}[{choice[k]}]{err[len(paths[k]):]}",
                              exc.detail) from None
        where = ", ".join(f"{grid_key(p)}[{i}] = {v[i]!r}"
                          for p, v, i in zip(paths, value_lists, choice))
        raise ConfigError(f"base.{err}" if err else "base",
                          f"{exc.detail} (in the run with {where})") from None
