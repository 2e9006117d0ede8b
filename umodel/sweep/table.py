"""The result table of a sweep: one row per run, written in part files, then consolidated.

Columns, in order:

``run_index``, ``run_id``
    Position in the grid's Cartesian product and :func:`~umodel.sweep.grid.run_hash` of
    the run's full configuration.
one column per grid path
    Named by the path (``controller.learning_rate``, ``seed``...); a path equal to a
    metric name (``steps``) is prefixed: ``grid.steps``.
every key of ``umodel simulate --json``
    Scalars as they are; a list with one entry per output becomes one column per output,
    ``relative_rmse_0``, ``relative_rmse_1``, ... (``null`` where the JSON has ``null``).
derived
    ``estimator``, ``learning_rate``, ``noise_snr_db`` (``null``: no noise) of the run, and
    the learning rate as a multiple of ``eta = 1/||phi||^2`` (Eq. 25):
    ``mu_over_eta_median`` is the median of ``mu_i(t) / eta(t)`` over the updates of the
    run (every LMS-family estimator); ``mu_over_eta`` is ``learning_rate`` for NLMS (where
    ``mu = lr eta`` exactly) and the run's median for ``lms``, ``eq38`` and ``eq36``, whose
    ``mu/eta`` changes from step to step; ``rate_bound_fraction`` is the learning rate as
    a fraction of the rule's own stability bound: ``lr / 2`` for NLMS (bound ``2 eta``,
    Eq. 36 with ``y' = 1``, ERRATA item 8), ``lr`` for ``eq38`` and ``eq36``. All three
    are ``null`` for RLS and PID.
``engine``, ``error``, ``config``
    Which simulator produced the row (``fast`` or ``python``); the one-line reason when
    the run raised (metrics are then ``null``), else ``null``; the run's configuration as
    JSON (``umodel simulate`` of that TOML reproduces the row).

Rows reach the disk in part files ``RESULTS.parquet.parts/part-*.parquet`` (each written
to a temporary name and renamed, so a part is whole or absent), which is what an
interrupted sweep resumes from; :func:`consolidate` writes ``RESULTS.parquet`` and removes
the parts. The table's metadata (``umodel.sweep.params``) lists its grid columns, so that
:func:`import_table` can hand the rows of a finished table to a later sweep: running a
sweep again, or with a larger grid, simulates only the runs not yet in the table.

The table and every part carry the sweep's identity in their metadata
(``umodel.sweep.identity``, :attr:`~umodel.sweep.grid.SweepSpec.identity`): a sweep
resumes only from its own files, and :func:`foreign_outputs` lists any other file in
its way (``umodel sweep`` refuses it unless ``--force``).
"""

from __future__ import annotations

import json
import math
import os
import uuid
from pathlib import Path

import numpy as np

__all__ = ["result_row", "failed_row", "flatten_summary", "rate_columns", "parts_dir",
           "write_part", "read_parts", "done_ids", "consolidate", "import_table",
           "file_identity", "foreign_outputs", "remove_parts", "LMS_FAMILY", "PARAMS_KEY",
           "IDENTITY_KEY"]

LMS_FAMILY = ("lms", "nlms", "eq38", "eq36")

#: parquet metadata key listing the grid-parameter columns of a table
PARAMS_KEY = "umodel.sweep.params"

#: parquet metadata key holding the identity of the sweep that wrote a table or part
IDENTITY_KEY = "umodel.sweep.identity"

#: types of columns that may be null in every row (anything else all-null is a float)
_NULL_TYPES = {"error": "string", "engine": "string", "estimator": "string",
               "diverged_at": "int64", "config": "string"}


def _clean(v):
    if isinstance(v, (np.bool_, bool)):
        return bool(v)
    if isinstance(v, np.integer):
        return int(v)
    if isinstance(v, (float, np.floating)):
        return float(v) if math.isfinite(v) else None
    return v


def flatten_summary(summary: dict) -> dict:
    """The ``simulate --json`` object as flat columns: lists become ``key_0, key_1, ...``,
    nested tables ``key.sub``; non-finite floats become ``None``."""
    out = {}
    for k, v in summary.items():
        if isinstance(v, (list, tuple, np.ndarray)):
            for i, x in enumerate(v):
                out[f"{k}_{i}"] = _clean(x)
        elif isinstance(v, dict):
            for k2, x in flatten_summary(v).items():
                out[f"{k}.{k2}"] = x
        else:
            out[k] = _clean(v)
    return out


def controller_of(cfg) -> tuple[str, float | None]:
    """``(estimator, learning_rate)`` of a checked run configuration (``"pid"``, None)."""
    spec = cfg.controller
    if spec is None:
        from ..config import default_imc
        imc = default_imc(cfg.plant)
        return imc.estimator, float(imc.learning_rate)
    if spec["type"] == "pid":
        return "pid", None
    return spec["imc"].estimator, float(spec["imc"].learning_rate)


def rate_columns(cfg, result=None) -> dict:
    """``estimator``, ``learning_rate``, ``noise_snr_db``, ``mu_over_eta``,
    ``mu_over_eta_median`` and ``rate_bound_fraction`` of a run (see the module notes)."""
    est, lr = controller_of(cfg)
    median = None
    if result is not None and est in LMS_FAMILY:
        mu = np.asarray(result.mu, float)
        eta = np.asarray(result.eta, float).reshape(len(mu), -1)
        with np.errstate(invalid="ignore", divide="ignore"):
            ratio = mu / eta
        ratio = ratio[np.isfinite(ratio)]
        median = float(np.median(ratio)) if ratio.size else None
    nominal = lr if est == "nlms" else (median if est in LMS_FAMILY else None)
    bound = lr / 2 if est == "nlms" else (lr if est in ("eq38", "eq36") else None)
    snr = cfg.noise_snr_db
    return {"estimator": est, "learning_rate": lr,
            "noise_snr_db": None if snr is None else float(snr),
            "mu_over_eta": nominal, "mu_over_eta_median": median,
            "rate_bound_fraction": bound}


def result_row(run_id: str, cfg, result, engine: str) -> dict:
    """The table row of a finished run."""
    row = {"run_id": run_id}
    row.update(flatten_summary(result.summary()))
    row.update(rate_columns(cfg, result))
    row["engine"], row["error"] = engine, None
    return row


def failed_row(run_id: str, cfg, engine: str, exc: BaseException) -> dict:
    """The row of a run that raised: its derived columns and the reason, no metrics."""
    row = {"run_id": run_id}
    row.update(rate_columns(cfg, None))
    reason = str(exc).splitlines()[0] if str(exc) else ""
    row["engine"], row["error"] = engine, f"{type(exc).__name__}: {reason}".rstrip(": ")
    return row


# -------------------------------------------------------------------- I/O
def parts_dir(out: str | Path) -> Path:
    """Folder of the part files of ``out``: ``RESULTS.parquet.parts`` next to it."""
    out = Path(out)
    return out.with_name(out.name + ".parts")


def _with_identity(table, identity: str | None):
    if identity is None:
        return table
    return table.replace_schema_metadata({**(table.schema.metadata or {}),
                                          IDENTITY_KEY: identity})


def file_identity(path: str | Path) -> str | None:
    """The sweep identity in a parquet file's metadata; ``None`` when the file is not a
    readable parquet file or has none (not a table of this version's sweeps)."""
    import pyarrow.parquet as pq
    try:
        meta = pq.read_schema(path).metadata or {}
    except Exception:  # noqa: BLE001 - not parquet, unreadable: not a sweep's file
        return None
    value = meta.get(IDENTITY_KEY.encode())
    return value.decode() if value is not None else None


def foreign_outputs(out: str | Path, identity: str) -> list[str]:
    """Files in a sweep's way that are not its own: ``out`` if it exists with another
    identity (or none), and the part files of another sweep in its parts folder, or a
    parts "folder" that is not one. Empty when the sweep may go on."""
    out = Path(out)
    found = []
    if out.exists() and file_identity(out) != identity:
        found.append(str(out))
    folder = parts_dir(out)
    if folder.exists() and not folder.is_dir():
        found.append(str(folder))
    elif folder.is_dir():
        found.extend(str(f) for f in sorted(folder.glob("part-*.parquet"))
                     if file_identity(f) != identity)
    return found


def _remove_parts(folder: Path) -> None:
    """Remove the part files (and their temporary files) from ``folder``, and the folder
    if nothing else is in it: a file a user put there is left alone."""
    if not folder.is_dir():
        return
    for f in list(folder.glob("part-*.parquet")) + list(folder.glob(".part-*.tmp")):
        f.unlink(missing_ok=True)
    try:
        folder.rmdir()
    except OSError:
        pass


def _to_arrow(rows: list[dict], columns: list[str] | None = None):
    import pyarrow as pa
    if columns is None:
        columns = []
        for r in rows:
            columns.extend(k for k in r if k not in columns)
    arrays = {}
    for c in columns:
        values = [r.get(c) for r in rows]
        try:
            arr = pa.array(values)
            if pa.types.is_null(arr.type):
                arr = pa.array(values, _NULL_TYPES.get(c, "float64"))
            arrays[c] = arr
        except (pa.ArrowInvalid, pa.ArrowTypeError):
            arrays[c] = pa.array([None if v is None else json.dumps(v, default=str)
                                  for v in values], pa.string())
    return pa.table(arrays)


def _write_atomic(table, path: Path):
    import pyarrow.parquet as pq
    tmp = path.with_name(f".{path.name}.{uuid.uuid4().hex[:8]}.tmp")
    try:
        pq.write_table(table, tmp)
        os.replace(tmp, path)
    finally:
        if tmp.exists():
            tmp.unlink()


def write_part(folder: Path, rows: list[dict], identity: str | None = None) -> Path:
    """Write one batch of rows as a new part file (atomically), with the sweep's
    ``identity`` in its metadata."""
    folder.mkdir(exist_ok=True)
    path = folder / f"part-{uuid.uuid4().hex[:12]}.parquet"
    _write_atomic(_with_identity(_to_arrow(rows), identity), path)
    return path


def read_parts(folder: Path) -> list[dict]:
    """Rows of every readable part file in ``folder`` (none if it does not exist)."""
    import pyarrow.parquet as pq
    rows = []
    if not folder.is_dir():
        return rows
    for f in sorted(folder.glob("part-*.parquet")):
        try:
            rows.extend(pq.read_table(f).to_pylist())
        except Exception:  # noqa: BLE001 - a damaged part is simply run again
            continue
    return rows


def done_ids(folder: Path) -> set[str]:
    """``run_id`` of the runs already in part files without an error (a run that raised
    is tried again)."""
    import pyarrow.parquet as pq
    ids = set()
    if not folder.is_dir():
        return ids
    for f in folder.glob("part-*.parquet"):
        try:
            t = pq.read_table(f)
        except Exception:  # noqa: BLE001
            continue
        errors = (t.column("error").to_pylist() if "error" in t.column_names
                  else [None] * t.num_rows)
        ids.update(r for r, e in zip(t.column("run_id").to_pylist(), errors) if e is None)
    return ids


def import_table(out: str | Path, identity: str | None = None) -> int:
    """Turn the rows of an existing table ``out`` into a part file, so that a sweep run
    again (perhaps with a larger grid) reuses them. Returns the number of rows (0 when
    ``out`` is missing or not a sweep table, or, with ``identity``, another sweep's)."""
    import pyarrow.parquet as pq
    out = Path(out)
    if not out.is_file():
        return 0
    if identity is not None and file_identity(out) != identity:
        return 0
    try:
        table = pq.read_table(out)
        params = json.loads((table.schema.metadata or {})[PARAMS_KEY.encode()])
    except Exception:  # noqa: BLE001 - not ours: it will be overwritten
        return 0
    drop = {"run_index", "config", *params}
    keep = [c for c in table.column_names if c not in drop]
    if "run_id" not in keep:
        return 0
    rows = table.select(keep).to_pylist()
    if rows:
        write_part(parts_dir(out), rows, identity)
    return len(rows)


def consolidate(runs, out: str | Path, remove_parts: bool = True,
                identity: str | None = None):
    """Write ``out`` from the part files: one row per planned run, in grid order.

    Rows of runs that are not in ``runs`` (left from an earlier, different sweep) are
    dropped. Raises ``KeyError`` naming a planned run without a row.

    Returns
    -------
    pyarrow.Table
        The table written.
    """
    out = Path(out)
    folder = parts_dir(out)
    by_id = {}
    for r in read_parts(folder):
        if r["run_id"] not in by_id or (by_id[r["run_id"]].get("error") is not None
                                        and r.get("error") is None):
            by_id[r["run_id"]] = r
    metric_names = set()
    for r in by_id.values():
        metric_names.update(r)
    rows, missing = [], []
    for run in runs:
        res = by_id.get(run.run_id)
        if res is None:
            missing.append(run.index)
            continue
        row = {"run_index": run.index, "run_id": run.run_id}
        for path, value in run.params.items():
            name = f"grid.{path}" if path in metric_names or path in row else path
            row[name] = value
        row.update((k, v) for k, v in res.items() if k != "run_id")
        from ..config.run import CONFIG_DIR_KEY
        # the run as written (relative paths stay relative to the sweep file's folder)
        row["config"] = json.dumps({k: v for k, v in run.data.items() if k != CONFIG_DIR_KEY},
                                   sort_keys=True, default=str)
        rows.append(row)
    if missing:
        raise KeyError(f"no result for runs {missing[:5]}")
    columns = []
    for r in sorted(rows, key=lambda r: r.get("error") is not None):
        columns.extend(k for k in r if k not in columns)
    tail = ["engine", "error", "config"]
    columns = [c for c in columns if c not in tail] + [c for c in tail if c in columns]
    table = _to_arrow(rows, columns or ["run_index", "run_id"])
    names = [c for c in columns if c not in ("run_index", "run_id", "config")
             and c not in metric_names]
    table = table.replace_schema_metadata({**(table.schema.metadata or {}),
                                           PARAMS_KEY: json.dumps(names)})
    _write_atomic(_with_identity(table, identity), out)
    if remove_parts:
        _remove_parts(folder)
    return table


#: public name of :func:`_remove_parts` (``consolidate`` has an argument of that name)
remove_parts = _remove_parts
