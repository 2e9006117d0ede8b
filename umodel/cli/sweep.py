"""``umodel sweep SWEEP.toml --out RESULTS.parquet [--workers N | --scheduler ADDRESS]``
(docs/contract.md section 4).

Every run's configuration is checked before anything runs (a bad grid value ends with
exit status 2 naming it, e.g. ``grid."controller.learning_rate"[2]``). Runs already in the
part files of an interrupted attempt, or in an existing RESULTS.parquet, are skipped
(``--fresh`` runs everything). Exit status 1 when some runs raised
(their rows, with the reason in column ``error``, are written all the same).
"""

from __future__ import annotations

import argparse
import re
import sys

from ..errors import ConfigError
from .common import check_output_path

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
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    return p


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


def main(args: argparse.Namespace) -> int:
    from ..sweep import expand, load_sweep
    spec = load_sweep(args.sweep)
    runs = expand(spec)
    out = check_output_path(args.out, "--out", (".parquet",))
    if args.workers is not None and args.workers < 0:
        raise ConfigError("--workers", f"expected an integer >= 0, got {args.workers}")
    if args.batch_size is not None and args.batch_size < 1:
        raise ConfigError("--batch-size", f"expected an integer >= 1, got {args.batch_size}")
    if args.scheduler is not None:
        _check_scheduler_address(args.scheduler)
    from ..sweep.runner import run_sweep
    report = run_sweep(runs, out, workers=args.workers, scheduler=args.scheduler,
                       batch_size=args.batch_size, engine=args.engine,
                       progress=not args.no_progress, fresh=args.fresh)
    print(f"{report.total} runs ({report.ran} run now, {report.skipped} from an earlier "
          f"attempt) in {report.seconds:.1f} s; {report.diverged} diverged; "
          f"wrote {out}", file=sys.stderr)
    if report.failed:
        print(f"umodel sweep: failed: {report.failed} of {report.total} runs raised; "
              f"their rows carry the reason in column 'error'", file=sys.stderr)
        return 1
    return 0
