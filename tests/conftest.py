"""Shared helpers of the test suite: fixture files, small plants, and running the CLI.

Fixture run files live in ``tests/data/``. ``run_cli`` runs ``umodel`` in-process
(``umodel.cli.main.main``) and returns ``(status, stdout, stderr)``; ``run_cli_subprocess``
runs ``python -m umodel`` as a user would, with ``PYTHONPATH`` set to this repository.
"""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

REPO = Path(__file__).resolve().parent.parent
DATA = Path(__file__).resolve().parent / "data"

#: the 2x2 U-model plant of ``data/umodel_2x2.toml``, as arrays
UMODEL_2X2 = dict(
    c0=np.array([0.2, -0.1]),
    a=np.array([[[0.5, 0.1], [0.0, 0.4]]]),
    coefficients=np.array([[[1.0, 0.3], [0.2, 0.8]], [[0.3, 0.0], [0.0, -0.2]]]),
    u_min=np.array([-1.0, -1.0]),
    u_max=np.array([1.0, 1.0]),
)


def umodel_2x2_plant():
    """The plant of ``data/umodel_2x2.toml`` built directly (no configuration)."""
    from umodel.plants import UModelPlant
    return UModelPlant(**{k: v.copy() for k, v in UMODEL_2X2.items()})


@pytest.fixture
def data_dir() -> Path:
    return DATA


@pytest.fixture
def run_cli(capsys):
    """Run ``umodel ARGS`` in-process; returns ``(status, stdout, stderr)``."""
    from umodel.cli.main import main

    def run(*args):
        capsys.readouterr()
        try:
            status = main([str(a) for a in args])
        except SystemExit as exc:  # argparse usage errors
            status = exc.code
        out, err = capsys.readouterr()
        return status, out, err
    return run


def run_cli_subprocess(*args, timeout=120):
    """Run ``python -m umodel ARGS`` with this repository first on ``PYTHONPATH``."""
    env = dict(os.environ)
    env["PYTHONPATH"] = str(REPO) + (os.pathsep + env["PYTHONPATH"]
                                     if env.get("PYTHONPATH") else "")
    env.setdefault("MPLBACKEND", "Agg")
    proc = subprocess.run([sys.executable, "-m", "umodel", *map(str, args)], env=env,
                          capture_output=True, text=True, timeout=timeout, cwd=REPO)
    return proc.returncode, proc.stdout, proc.stderr


def write_toml(tmp_path: Path, text: str, name: str = "run.toml") -> Path:
    path = tmp_path / name
    path.write_text(text)
    return path
