"""``umodel reproduce [--out DIR] [--quick]``: the paper's Section 6 experiments, figures,
tables and summary (see :mod:`umodel.experiments.section6`)."""

from __future__ import annotations

import argparse
import os
import tempfile
from pathlib import Path

from ..errors import ConfigError

__all__ = ["add_parser", "main"]


def add_parser(sub):
    p = sub.add_parser("reproduce", help="run the paper's experiments (Figs. 5-10)",
                       description="Run every experiment of the paper's Section 6 and write "
                                   "fig5.png ... fig10.png, workspace.png, metrics.csv, "
                                   "metrics.md and summary.json.")
    p.add_argument("--out", default="reproduce-out", metavar="DIR",
                   help="output folder (created; default: reproduce-out)")
    p.add_argument("--quick", action="store_true",
                   help="shorter runs (for tests and a first look)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    from .simulate import add_engine_option
    add_engine_option(p)
    return p


def _output_folder(path: str) -> Path:
    """The output folder, made and checked writable before any experiment runs: a folder
    that cannot be (``/proc/x``, a read-only place) is an option error, one line."""
    out = Path(path)
    if not str(path):
        raise ConfigError("--out", "expected a folder name, got ''")
    if out.exists() and not out.is_dir():
        raise ConfigError("--out", f"{str(out)!r} exists and is not a folder")
    if not out.parent.exists():
        raise ConfigError("--out", f"folder {str(out.parent)!r} does not exist")
    try:
        out.mkdir(exist_ok=True)
        fd, probe = tempfile.mkstemp(prefix=".probe-", dir=out)
        os.close(fd)
        os.unlink(probe)
    except OSError as exc:
        raise ConfigError("--out", f"cannot write in {str(out)!r}: "
                                   f"{exc.strerror or exc}") from None
    return out


def main(args: argparse.Namespace) -> int:
    from ..experiments import reproduce
    out = _output_folder(args.out)
    from .simulate import notifier
    summary = reproduce(out, quick=args.quick, progress=not args.no_progress,
                        engine=args.engine, notify=notifier("reproduce"))
    print(f"wrote {out}/fig5.png ... fig10.png, default_*.png, pid_retuned_strings.png, "
          f"workspace.png, metrics.csv, metrics.md, summary.json "
          f"({summary['meta']['seconds']:.1f} s)")
    print((out / "metrics.md").read_text())
    return 0
