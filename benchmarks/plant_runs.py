"""The runs of the benchmarks whose plants a user would bring (``held_plants.py``,
``user_plants.py``): a run file per plant, seed and controller, run as ``umodel
simulate`` runs it."""

from __future__ import annotations

import argparse
import sys
import tempfile
import textwrap
from pathlib import Path

import numpy as np


def rk4(f, x, h: float, substeps: int, post=None):
    """``x`` after ``substeps`` RK4 steps of ``h`` on ``dx/dt = f(x)`` (the input held,
    inside ``f``); ``post(x)``, if given, after each step (a level clipped to its
    tank)."""
    for _ in range(substeps):
        k1 = f(x)
        k2 = f(x + 0.5 * h * k1)
        k3 = f(x + 0.5 * h * k2)
        k4 = f(x + h * k3)
        x = x + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
        if post is not None:
            x = post(x)
    return x


def write_run(folder: Path, module: str, factory: str, levels, hold: int, steps: int,
              snr: float, seed: int, controller: str) -> Path:
    """A run file: ``[plant] type = "python"`` with ``module:factory``, steps between
    ``levels``, ``snr`` dB of output noise, ``controller`` the body of a
    ``[controller]`` table (empty: none, the default controller)."""
    body = textwrap.dedent(f"""\
        steps = {steps}
        seed = {seed}
        [plant]
        type = "python"
        factory = "{module}:{factory}"
        noise_snr_db = {snr}
        [reference]
        type = "steps"
        levels = {levels}
        hold = {hold}
        """) + (f"[controller]\n{controller}\n" if controller else "")
    path = folder / f"{factory}-{seed}-{len(list(folder.iterdir()))}.toml"   # one per run
    path.write_text(body)
    return path


def run_all(cases, seeds: int, columns, write) -> dict:
    """``{(case, seed, column): summary}`` of every run, on the compiled engine;
    ``write(folder, case, seed, controller)`` writes a run's file, ``columns`` are
    ``(name, controller)`` pairs. Each run's relative RMSE goes to stderr as it ends."""
    sys.path.insert(0, str(Path(__file__).resolve().parent))
    from umodel.config import load_config
    from umodel.engine import run
    out = {}
    with tempfile.TemporaryDirectory() as tmp:
        for c in cases:
            for s in range(seeds):
                for name, table in columns:
                    cfg = load_config(write(Path(tmp), c, s, table))
                    out[c, s, name] = summary = run(cfg, "auto", False).summary()
                    print(f"{c} seed {s} {name}: {max(summary['relative_rmse']):.3f}",
                          file=sys.stderr, flush=True)
    return out


def parse_args(argv, doc: str, cases) -> tuple[list[str], int]:
    """``--plants`` (of ``cases``) and ``--seeds`` of a benchmark whose docstring is
    ``doc``."""
    ap = argparse.ArgumentParser(description=doc.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=3)
    ap.add_argument("--plants", default=",".join(cases))
    a = ap.parse_args(argv)
    chosen = a.plants.split(",")
    for c in chosen:
        if c not in cases:
            sys.exit(f"unknown plant {c!r}; choose from {', '.join(cases)}")
    return chosen, a.seeds


def print_medians(rows, cases, seeds: int, names) -> None:
    """The table of each plant's median over the seeds, per column; ``rows[case, seed,
    name][0]`` is a run's figure."""
    print("\n| plant | " + " | ".join(f"median {n}" for n in names) + " |")
    print("|---|" + "---:|" * len(names))
    for c in cases:
        med = [np.median([rows[c, s, n][0] for s in range(seeds)]) for n in names]
        print(f"| {c} | " + " | ".join(f"{v:.3f}" for v in med) + " |")
