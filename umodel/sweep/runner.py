"""Running a sweep on Dask: batches of runs per task, part files as they finish, resume.

:func:`run_sweep` takes the planned runs of :func:`~umodel.sweep.grid.expand`, skips those
whose ``run_id`` is already in the part files next to the output (an interrupted sweep
resumes where it stopped), sends the rest to a ``dask.distributed`` cluster in batches
(:func:`run_batch`, many runs per task so that scheduling costs little), writes each
finished batch as a part file, and consolidates the table at the end.

The per-run simulator is pluggable (:func:`resolve_engine`): ``umodel.engine.run``
when it can be imported, else :func:`umodel.config.run_config`; both return a
:class:`~umodel.simulation.SimulationResult` with the same metrics. When the fast path
also offers ``umodel.engine.run_many`` (many runs in one compiled call), a batch goes through it
in one call. Rows say which engine made them (``engine``: ``fast`` means through
:mod:`umodel.fast`, which itself falls back to the reference for what it does not cover).
"""

from __future__ import annotations

import contextlib
import logging
import math
import os
import signal
import sys
import threading
import warnings
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

from ..errors import UModelError
from .table import (consolidate, done_ids, failed_row, import_table, parts_dir,
                    remove_parts, result_row, write_part)

__all__ = ["run_sweep", "run_batch", "resolve_engine", "SweepReport", "ENGINES",
           "default_workers", "WORKER_WAIT_S"]

ENGINES = ("auto", "fast", "python")

#: how long to try to connect to an existing scheduler
CONNECT_TIMEOUT_S = 10.0

#: how long to wait for a worker to join an existing scheduler before giving up
WORKER_WAIT_S = 60.0

#: one process per core: compiled and BLAS code in each worker keeps to one thread
_ONE_THREAD = {"NUMBA_NUM_THREADS": "1", "OMP_NUM_THREADS": "1",
               "OPENBLAS_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}

#: cap on runs per Dask task (a bound on the work lost when a sweep is interrupted)
MAX_BATCH = 200

#: where the local cluster's dashboard listens unless asked otherwise: this machine only
#: (it has no authentication), on a free port
DASHBOARD_ADDRESS = "127.0.0.1:0"


@dataclass(frozen=True)
class SweepReport:
    """What :func:`run_sweep` did."""

    total: int
    """Runs in the sweep."""
    ran: int
    """Runs simulated now."""
    skipped: int
    """Runs found in the part files of an earlier attempt."""
    failed: int
    """Rows whose run raised (column ``error``)."""
    diverged: int
    """Rows with ``diverged`` true."""
    batches: int
    """Dask tasks submitted."""
    seconds: float
    """Wall time of the simulation phase (cluster start-up included)."""
    invalid: int = 0
    """Rows with ``invalid`` true (rejected measurements or non-finite metrics)."""


def _python_run(cfg):
    from ..config import run_config as run
    return run(cfg, record_parameters=False)


def _fast_run(cfg):
    from ..engine import run
    return run(cfg, "auto", record_parameters=False)


def resolve_engine(name: str = "auto") -> tuple[Callable, str]:
    """The per-run function ``cfg -> SimulationResult`` and its name.

    ``auto`` takes ``umodel.engine.run`` when it can be imported and
    :func:`umodel.config.run` otherwise; ``fast`` insists on the former.
    """
    if name not in ENGINES:
        raise UModelError(f"unknown engine {name!r} (expected one of {', '.join(ENGINES)})")
    if name in ("auto", "fast"):
        try:
            from .. import fast  # noqa: F401 - the compiled engine is importable
            return _fast_run, "fast"
        except ImportError as exc:
            if name == "fast":
                raise UModelError(f"the fast engine is not available: {exc}") from None
    return _python_run, "python"


def run_batch(items: list[tuple[str, dict]], engine: str = "auto") -> list[dict]:
    """Simulate a batch of runs; the unit of work of one Dask task.

    Parameters
    ----------
    items : list of (run_id, configuration data)
    engine : {"auto", "fast", "python"}
        With ``auto``, a configuration the fast engine declines (``NotImplementedError``)
        runs on the Python engine.

    Returns
    -------
    list of dict
        One table row per run (:func:`~umodel.sweep.table.result_row`); a run that raised
        gives a row with the reason in ``error`` instead of failing the batch.
    """
    from ..config import parse_config
    fn, name = resolve_engine(engine)
    with warnings.catch_warnings():
        # overflow on the way to divergence: the row records it (``diverged``)
        warnings.simplefilter("ignore", RuntimeWarning)
        batch = _fast_batch() if name == "fast" else None
        if batch is not None and len(items) > 1:
            cfgs = [parse_config(data) for _, data in items]
            try:
                results = batch(cfgs)
            except Exception:  # noqa: BLE001 - run one by one to find the failing run
                results = None
            if results is not None:
                return [result_row(rid, cfg, res, name)
                        for (rid, _), cfg, res in zip(items, cfgs, results)]
        return [_run_one(run_id, data, fn, name, engine, parse_config)
                for run_id, data in items]


def _fast_batch():
    """:func:`umodel.engine.run_many` (many runs in one compiled call), if the compiled
    engine can be imported."""
    try:
        from .. import fast  # noqa: F401
    except ImportError:
        return None
    from ..engine import run_many
    return run_many


def _run_one(run_id, data, fn, name, engine, parse_config) -> dict:
    cfg = parse_config(data)
    used_fn, used = fn, name
    try:
        try:
            result = used_fn(cfg)
        except NotImplementedError:
            if engine != "auto" or name == "python":
                raise
            used_fn, used = _python_run, "python"
            result = used_fn(cfg)
        return result_row(run_id, cfg, result, used)
    except Exception as exc:  # noqa: BLE001 - recorded in the row, the sweep goes on
        return failed_row(run_id, cfg, used, exc)


def default_workers() -> int:
    """Cores this process may use."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # pragma: no cover - not Linux
        return max(1, os.cpu_count() or 1)


def _batches(items: list, size: int) -> list[list]:
    return [items[i:i + size] for i in range(0, len(items), size)]


def _import_dask():
    try:
        import distributed
    except ImportError as exc:
        raise UModelError(f"running a sweep needs dask.distributed ({exc}); install the "
                          f"'sweep' extra: pip install 'umodel[sweep]' (in a clone of the "
                          f"repository: pip install '.[sweep]')") from None
    return distributed


def run_sweep(runs, out: str | Path, *, workers: int | None = None,
              scheduler: str | None = None, batch_size: int | None = None,
              engine: str = "auto", progress: bool = True, fresh: bool = False,
              consolidate_table: bool = True, identity: str | None = None,
              dashboard_address: str = DASHBOARD_ADDRESS) -> SweepReport:
    """Run the sweep ``runs`` and write the table ``out`` (parquet).

    Parameters
    ----------
    runs : list of PlannedRun
        From :func:`~umodel.sweep.grid.expand` (already checked).
    out : path
        The table; part files go to ``out + ".parts"`` while the sweep runs.
    workers : int, optional
        Worker processes of the local cluster (default: the cores available); 0 runs
        in this process without Dask. Ignored with ``scheduler``.
    scheduler : str, optional
        Address of a running ``dask.distributed`` scheduler (``tcp://host:port``); its
        workers must be able to import ``umodel``.
    batch_size : int, optional
        Runs per Dask task (default: about four tasks per worker thread, at most
        :data:`MAX_BATCH`).
    engine : {"auto", "fast", "python"}
    progress : bool
        Show a progress bar (tqdm, on stderr).
    fresh : bool
        Simulate every run: discard the part files of an earlier attempt and ignore the
        rows of an existing ``out``, instead of reusing them.
    consolidate_table : bool
        Write ``out`` at the end (False leaves only the part files; for tests of resume).
    identity : str, optional
        The sweep's :attr:`~umodel.sweep.grid.SweepSpec.identity`, written into the
        table's and the parts' metadata; an existing ``out`` is then resumed from only
        if it carries the same (``umodel sweep`` refuses any other file beforehand).
    dashboard_address : str
        ``HOST:PORT`` of the local cluster's dashboard (default: loopback, a free port).
    """
    import time

    from tqdm import tqdm

    out = Path(out)
    folder = parts_dir(out)
    if fresh:
        remove_parts(folder)
    resolve_engine(engine)  # fail here, not on every worker, if "fast" is missing
    if not fresh:
        import_table(out, identity)
    done = done_ids(folder)
    todo = [r for r in runs if r.run_id not in done]
    skipped = len(runs) - len(todo)
    t0 = time.perf_counter()
    n_batches = 0
    bar = tqdm(total=len(runs), initial=skipped, unit="run", disable=not progress,
               file=sys.stderr, dynamic_ncols=True, desc="sweep")
    try:
        if todo:
            items = [(r.run_id, r.data) for r in todo]
            if workers == 0 and scheduler is None:
                size = batch_size or max(1, min(MAX_BATCH, math.ceil(len(items) / 4)))
                for batch in _batches(items, size):
                    n_batches += 1
                    rows = run_batch(batch, engine)
                    write_part(folder, rows, identity)
                    bar.update(len(rows))
            else:
                n_batches = _run_on_dask(items, folder, bar, workers, scheduler, batch_size,
                                         engine, identity, dashboard_address)
    finally:
        bar.close()
    seconds = time.perf_counter() - t0
    failed = diverged = invalid = 0
    if consolidate_table:
        table = consolidate(runs, out, identity=identity)
        cols = table.column_names
        if "error" in cols:
            failed = sum(e is not None for e in table.column("error").to_pylist())
        if "diverged" in cols:
            diverged = sum(bool(d) for d in table.column("diverged").to_pylist())
        if "invalid" in cols:
            invalid = sum(bool(d) for d in table.column("invalid").to_pylist())
    return SweepReport(total=len(runs), ran=len(todo), skipped=skipped, failed=failed,
                       diverged=diverged, batches=n_batches, seconds=seconds,
                       invalid=invalid)


@contextlib.contextmanager
def _sigint_ignored():
    """SIGINT ignored in this process for the block (in the main thread only: elsewhere
    signal handlers cannot be set, and nothing is changed)."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    old = signal.signal(signal.SIGINT, signal.SIG_IGN)
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, old)


def _run_on_dask(items, folder, bar, workers, scheduler, batch_size, engine, identity=None,
                 dashboard_address=DASHBOARD_ADDRESS) -> int:
    distributed = _import_dask()
    cluster = client = None
    try:
        if scheduler is not None:
            try:
                client = distributed.Client(scheduler, timeout=f"{CONNECT_TIMEOUT_S}s")
            except (OSError, TimeoutError) as exc:
                raise UModelError(f"cannot reach the scheduler at {scheduler}: {exc}") \
                    from None
            try:
                client.wait_for_workers(1, timeout=WORKER_WAIT_S)
            except TimeoutError:
                raise UModelError(f"no worker joined the scheduler at {scheduler} within "
                                  f"{WORKER_WAIT_S:g} s") from None
        else:
            n = workers or default_workers()
            # Ctrl-C in a terminal signals the whole process group: worker processes
            # started while SIGINT is ignored keep ignoring it (Python installs its
            # KeyboardInterrupt handler only over the default disposition), so only this
            # process sees it and closes the cluster, without a traceback from each worker.
            # Logs below CRITICAL stay quiet too: a worker that outlives the scheduler by a
            # heartbeat while the cluster closes logs an ERROR; a task's own failure reaches
            # this process through its future and is reported below
            with _sigint_ignored():
                cluster = distributed.LocalCluster(
                    n_workers=n, threads_per_worker=1, processes=True, host="127.0.0.1",
                    dashboard_address=dashboard_address, silence_logs=logging.CRITICAL,
                    env=dict(_ONE_THREAD))
            client = distributed.Client(cluster)
        threads = max(1, sum(client.nthreads().values()))
        size = batch_size or max(1, min(MAX_BATCH, math.ceil(len(items) / (4 * threads))))
        batches = _batches(items, size)
        futures = [client.submit(run_batch, b, engine, pure=False) for b in batches]
        for fut in distributed.as_completed(futures):
            try:
                rows = fut.result()
            except Exception as exc:  # noqa: BLE001 - the task, not a run, failed
                hint = (" (can the workers import umodel?)"
                        if isinstance(exc, ImportError) else "")
                raise UModelError(f"a Dask task failed: {type(exc).__name__}: "
                                  f"{str(exc).splitlines()[0] if str(exc) else ''}{hint}; "
                                  f"finished runs are kept for a restart") from exc
            write_part(folder, rows, identity)
            bar.update(len(rows))
        return len(batches)
    finally:
        if client is not None:
            client.close()
        if cluster is not None:
            cluster.close()
