"""``umodel plot-sweep RESULTS.parquet [--out FIG.png]``: the stability map of a sweep
(relative RMSE and divergence over ``mu/eta`` and SNR, with the bounds of Eq. 28 and 36)."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from ..errors import ConfigError
from .common import check_output_path, replaced_atomically

__all__ = ["add_parser", "main"]


def add_parser(sub):
    p = sub.add_parser(
        "plot-sweep", help="draw the stability map of a sweep table",
        description="Tracking error (relative RMSE, log colour) and divergence (marked) "
                    "over the learning rate as a multiple of eta and the SNR, with the "
                    "bounds mu = eta (Eq. 28) and mu = 2 eta (Eq. 36).")
    p.add_argument("table", help="result table written by umodel sweep (parquet)")
    p.add_argument("--out", metavar="FIG.png",
                   help="figure file (.png, .pdf, .svg; default: the table's name with .png)")
    p.add_argument("--title", help="figure title")
    return p


def main(args: argparse.Namespace) -> int:
    src = Path(args.table)
    if src.is_dir():
        raise ConfigError(str(src), "is a folder; expected the result table (a .parquet "
                                    "file) written by umodel sweep --out")
    if not src.exists():
        raise ConfigError(str(src), "cannot read file: no such file")
    if not src.is_file():
        raise ConfigError(str(src), "cannot read file: not a regular file")
    out = Path(args.out) if args.out else src.with_suffix(".png")
    check_output_path(str(out), "--out", (".png", ".pdf", ".svg"))
    # the sweep extra; a missing one is reported by umodel.cli.main (pyarrow checked here:
    # pandas' reader would raise inside the try below, read as an unreadable table)
    import pandas as pd
    import pyarrow  # noqa: F401
    try:
        df = pd.read_parquet(src)
    except Exception as exc:  # noqa: BLE001 - any reader failure is a bad input file
        raise ConfigError(str(src), f"not a readable parquet table: "
                                    f"{str(exc).splitlines()[0] if str(exc) else exc}")
    from ..sweep.plot import stability_map
    with replaced_atomically(out) as tmp:
        stability_map(df, tmp, title=args.title, source=str(src))
    print(f"wrote {out}", file=sys.stderr)
    return 0
