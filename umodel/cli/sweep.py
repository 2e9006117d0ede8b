"""``umodel sweep SWEEP.toml --out RESULTS.parquet [--workers N | --scheduler ADDRESS]``
(docs/contract.md section 4).

Every run's configuration is checked before anything runs (a bad grid value ends with
exit status 2 naming it, e.g. ``grid."controller.learning_rate"[2]``). Runs already in the
part files of an interrupted attempt, or in an existing RESULTS.parquet of the same sweep
(its identity is in the file's metadata), are skipped (``--fresh`` runs everything); any
other existing RESULTS.parquet is refused unless ``--force``. Exit status 1 when some runs
raised (their rows, with the reason in column ``error``, are written all the same).
"""

from __future__ import annotations

import argparse
import re
import sys

from ..errors import ConfigError
from ..sweep.grid import MAX_RUNS, MAX_RUNS_LIMIT
from .common import check_output_path

#: the dashboard's default address (as umodel.sweep.runner.DASHBOARD_ADDRESS, which
#: needs the sweep extra to import)
DASHBOARD_ADDRESS = "127.0.0.1:0"

__all__ = ["add_parser", "main"]


def add_parser(sub):
    p = sub.add_parser(
        "sweep", help="run the Cartesian product of a grid of configurations",
        description="Run every configuration of a sweep file ([base] run configuration, "
                    "[grid] of dotted paths into it) on a Dask cluster and write one "
                    "table row per run. An interrupted sweep resumes where it stopped.")
    p.add_argument("sweep", help="sweep file (TOML with [base] and [grid])")
    p.add_argument("--out", required=True, metavar="RESULTS.parquet",
                   help="result table (parquet); part files go to RESULTS.parquet.parts/ "
                        "while the sweep runs")
    where = p.add_mutually_exclusive_group()
    where.add_argument("--workers", type=int, metavar="N",
                       help="worker processes of the local Dask cluster (default: the "
                            "cores available; 0 = run in this process, no Dask)")
    where.add_argument("--scheduler", metavar="ADDRESS",
                       help="use a running dask.distributed scheduler, e.g. "
                            "tcp://127.0.0.1:8786 (its workers must import umodel)")
    p.add_argument("--batch-size", type=int, metavar="N",
                   help="runs per Dask task (default: about 4 tasks per worker, at most 200)")
    p.add_argument("--engine", choices=("auto", "fast", "python"), default="auto",
                   help="per-run simulator: the compiled fast path if available (auto), "
                        "or insist on one (default: auto)")
    p.add_argument("--fresh", action="store_true",
                   help="simulate every run again: ignore the part files of an interrupted "
                        "attempt and the rows of an existing RESULTS.parquet")
    p.add_argument("--force", action="store_true",
                   help="replace an existing RESULTS.parquet (or part files) that is not "
                        "this sweep's; without it such a file is refused")
    p.add_argument("--max-runs", type=int, metavar="N",
                   help=f"allow a grid of up to N runs (default {MAX_RUNS}; at most "
                        f"{MAX_RUNS_LIMIT})")
    p.add_argument("--dashboard-address", metavar="HOST:PORT", default=DASHBOARD_ADDRESS,
                   help="where the local cluster's Dask dashboard listens (default "
                        f"{DASHBOARD_ADDRESS}: this machine only, a free port; it has no "
                        "authentication)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    return p


#: local worker processes per core ``--workers`` may ask for
WORKERS_PER_CORE = 4
#: the largest ``--batch-size``
MAX_BATCH_SIZE = 10_000


#: a scheduler's address as dask.distributed takes it: ``[tcp|tls|ucx|ws|wss://]HOST:PORT``
_ADDRESS = re.compile(
    r"^(?:(tcp|tls|ucx|ws|wss)://)?(\[[0-9a-fA-F:.]+\]|[^:/\s\[\]]+):(\d{1,5})$")


def _check_scheduler_address(address: str):
    """A scheduler address that cannot be one is an option error (exit 2), not a failure
    to connect: ``tcp://HOST:PORT`` (or another of :data:`_ADDRESS`'s schemes, or
    ``HOST:PORT``)."""
    m = _ADDRESS.match(address)
    if m is None or not 0 < int(m.group(3)) < 65536:
        raise ConfigError("--scheduler", f"expected an address like tcp://127.0.0.1:8786 "
                                         f"(tcp://, tls://, ucx://, ws:// or wss://, a host "
                                         f"and a port 1-65535), got {address!r}")


def _check_options(args):
    """Every option checked before the sweep file is expanded or anything runs."""
    from ..sweep.runner import default_workers
    cores = default_workers()
    if args.workers is not None and not 0 <= args.workers <= WORKERS_PER_CORE * cores:
        raise ConfigError("--workers", f"expected an integer 0 .. {WORKERS_PER_CORE * cores} "
                                       f"({WORKERS_PER_CORE} per core available), got "
                                       f"{args.workers}")
    if args.batch_size is not None and not 1 <= args.batch_size <= MAX_BATCH_SIZE:
        raise ConfigError("--batch-size", f"expected an integer 1 .. {MAX_BATCH_SIZE}, got "
                                          f"{args.batch_size}")
    if args.max_runs is not None and not 1 <= args.max_runs <= MAX_RUNS_LIMIT:
        raise ConfigError("--max-runs", f"expected an integer 1 .. {MAX_RUNS_LIMIT}, got "
                                        f"{args.max_runs}")
    if args.scheduler is not None:
        _check_scheduler_address(args.scheduler)
    m = _ADDRESS.match(args.dashboard_address)
    if m is None or m.group(1) is not None or not 0 <= int(m.group(3)) < 65536:
        raise ConfigError("--dashboard-address", f"expected HOST:PORT (port 0 = any free "
                                                 f"one), got {args.dashboard_address!r}")


def _claim(out, identity: str, force: bool):
    """Refuse files in the sweep's way that are not its own, unless ``force``: then the
    part files of another sweep are removed (the table is replaced at the end)."""
    from ..sweep.table import foreign_outputs, parts_dir
    found = foreign_outputs(out, identity)
    if not found:
        return
    folder = parts_dir(out)
    if not force or (folder.exists() and not folder.is_dir()):
        what = ("exists and is not this sweep's result table (another sweep's, or not a "
                "sweep table)" if found[0] == str(out) else
                f"has part files of another sweep in {str(folder)!r}" if folder.is_dir()
                else f"needs the folder {str(folder)!r}, which is a file")
        raise ConfigError("--out", f"{str(out)!r} {what}: refused, to keep it"
                                   + ("" if folder.exists() and not folder.is_dir()
                                      else "; --force replaces it"))
    from pathlib import Path
    for f in found:
        if Path(f).parent == folder:
            Path(f).unlink(missing_ok=True)


def _prepare_kernels(runs=()) -> None:
    """Compile (or load) the controller kernels here, with the line that says so, before
    the local workers start: they then load them from the cache. (Each worker would
    otherwise compile them behind a progress bar that stays at 0%.) The receding
    horizon's kernel too when a run has ``[controller] horizon`` above 1. Without numba
    the runs use the Python engine, and nothing is done."""
    try:
        from ..fast import prepare
    except ImportError:
        return
    from .simulate import notifier
    horizon = any(isinstance(r.data.get("controller"), dict)
                  and (r.data["controller"].get("horizon") or 1) > 1 for r in runs)
    notify = notifier("sweep")
    prepare(("closed_loop",) + (("horizon_s",) if horizon else ()), notify)
    if not horizon and any(_may_hand_over(r.data) for r in runs):
        from ..fast.prepare import COMPILE_ESTIMATE_S, is_cached
        if not is_cached("horizon_s"):
            notify(f"a run whose supervisor hands over to the receding horizon compiles "
                   f"that kernel on first use (about {COMPILE_ESTIMATE_S['horizon_s']} s, "
                   f"behind the progress bar)")


def _may_hand_over(data: dict) -> bool:
    """Whether a run's controller may hand over to the receding horizon: its
    ``[controller]`` keys read over the plant's default estimator
    (:func:`umodel.config.default_imc`: NLMS on a ``umodel`` plant, RLS elsewhere), then
    :func:`umodel.control.imc.hands_over`. No plant is built. A table that does not
    read is the run's own error, reported when it runs."""
    from ..config.keys import read_imc
    from ..config.schema import Table
    from ..control.imc import IMCConfig, hands_over
    from ..errors import UModelError
    c = data.get("controller")
    c = c if isinstance(c, dict) else {}
    if c.get("type", "umodel-imc") != "umodel-imc":
        return False
    plant = data.get("plant")
    base = (IMCConfig(estimator="nlms", learning_rate=0.5)
            if isinstance(plant, dict) and plant.get("type") == "umodel"
            else IMCConfig(estimator="rls", learning_rate=0.999))
    try:
        return hands_over(read_imc(Table(c, "controller"), base))
    except UModelError:
        return False


def main(args: argparse.Namespace) -> int:
    from ..sweep import expand, load_sweep
    _check_options(args)
    out = check_output_path(args.out, "--out", (".parquet",))
    spec = load_sweep(args.sweep)
    runs = expand(spec, max_runs=args.max_runs or MAX_RUNS)
    _claim(out, spec.identity, args.force)
    if args.engine != "python" and args.scheduler is None:
        _prepare_kernels(runs)
    from ..sweep.runner import run_sweep
    report = run_sweep(runs, out, workers=args.workers, scheduler=args.scheduler,
                       batch_size=args.batch_size, engine=args.engine,
                       progress=not args.no_progress, fresh=args.fresh,
                       identity=spec.identity, dashboard_address=args.dashboard_address)
    print(f"{report.total} runs ({report.ran} run now, {report.skipped} from an earlier "
          f"attempt) in {report.seconds:.1f} s; {report.diverged} diverged; "
          f"{report.invalid} invalid; wrote {out}", file=sys.stderr)
    if report.failed:
        print(f"umodel sweep: failed: {report.failed} of {report.total} runs raised; "
              f"their rows carry the reason in column 'error'", file=sys.stderr)
        return 1
    return 0
