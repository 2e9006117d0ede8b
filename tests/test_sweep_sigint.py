"""Ctrl-C at many points of a sweep: each ends it cleanly, and the sweep then resumes to
the table an uninterrupted sweep writes.

Ctrl-C in a terminal signals the whole process group, so each attempt runs in its own
session and SIGINT goes to the group. The points are events, not clock times (a loaded
machine moves clock times from one phase to another): a number of new part files written
(between runs), then a delay (inside the next run); on a local Dask cluster also the
moment its first worker process exists (the cluster starting). Each attempt resumes the
one before. An attempt that does not end within a generous bound is killed and fails the
test, so the test always stops by itself. A sweep that finished before its signal
(exit 0) is as clean as one interrupted (exit 130).
"""

from __future__ import annotations

import math
import os
import signal
import subprocess
import sys
import textwrap
import time

import pytest

pd = pytest.importorskip("pandas")
pytest.importorskip("distributed")

from conftest import REPO  # noqa: E402
from umodel.cli.main import main as cli  # noqa: E402
from umodel.sweep.table import parts_dir  # noqa: E402

SWEEP = textwrap.dedent("""
    [base]
    steps = 100
    seed = 0
    [base.plant]
    type = "heat-exchanger"
    noise_snr_db = 20
    [base.reference]
    type = "reachable-steps"
    hold = 25
    [base.controller]
    estimator = "nlms"
    learning_rate = 0.5
    excitation_steps = 25
    [grid]
    "controller.learning_rate" = [0.5, 1.0]
    seed = [0, 1, 2, 3, 4, 5, 6, 7]
""")

#: where each attempt is interrupted: the event ("parts": new part files written,
#: "children": processes beside the command), its count, a delay after it (s), and
#: ``--workers``
POINTS = [("parts", 1, 0.0, "0"), ("parts", 1, 0.15, "0"), ("parts", 2, 0.3, "0"),
          ("children", 1, 0.0, "1"), ("parts", 1, 0.1, "1")]

#: bound on one attempt (start-up, the signal, the cluster's close) on a loaded machine
ATTEMPT_S = 120.0


def _parts(out) -> int:
    return len(list(parts_dir(out).glob("part-*.parquet")))


def _group_size(pgid: int) -> int:
    """Processes in the group ``pgid`` (from /proc: field 5 of /proc/PID/stat)."""
    n = 0
    for entry in os.listdir("/proc"):
        if entry.isdigit():
            try:
                with open(f"/proc/{entry}/stat") as fh:
                    fields = fh.read().rsplit(")", 1)[1].split()
            except OSError:
                continue
            n += int(fields[2]) == pgid
    return n


def _group_gone(pgid: int, wait_s: float = 30.0) -> bool:
    """Every process of the attempt's group (the command, Dask's workers) has ended."""
    deadline = time.monotonic() + wait_s
    while time.monotonic() < deadline:
        try:
            os.killpg(pgid, 0)
        except ProcessLookupError:
            return True
        time.sleep(0.1)
    return False


def _attempt(sweep, out, kind, count, delay, workers):
    env = dict(os.environ, PYTHONPATH=str(REPO), MPLBACKEND="Agg")
    before = _parts(out)
    p = subprocess.Popen([sys.executable, "-m", "umodel", "sweep", str(sweep), "--out",
                          str(out), "--workers", workers, "--engine", "python",
                          "--batch-size", "1", "--no-progress"], env=env,
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                         start_new_session=True,
                         # SIGINT may be ignored in a background job: the default back
                         preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
    try:
        start = time.monotonic()
        while p.poll() is None and time.monotonic() - start < ATTEMPT_S:
            if (kind == "parts" and _parts(out) >= before + count) or \
                    (kind == "children" and _group_size(p.pid) > count):
                break
            time.sleep(0.02)
        time.sleep(delay)
        if p.poll() is None:
            os.killpg(p.pid, signal.SIGINT)
        _, err = p.communicate(timeout=ATTEMPT_S)
    except subprocess.TimeoutExpired:
        os.killpg(p.pid, signal.SIGKILL)
        p.communicate(timeout=30)
        pytest.fail(f"the sweep did not end within {ATTEMPT_S:g} s of SIGINT "
                    f"({kind} {count} + {delay} s, workers {workers})")
    assert _group_gone(p.pid), f"processes left after SIGINT ({kind} {count} + {delay} s)"
    return p.returncode, err


def _same(a, b):
    assert list(a.columns) == list(b.columns)
    for c in a.columns:
        if c == "seconds":
            continue
        for x, y in zip(a[c], b[c]):
            assert (x == y) or (isinstance(x, float) and math.isnan(x)
                                and isinstance(y, float) and math.isnan(y)), (c, x, y)


def test_sigint_at_many_points_ends_cleanly_and_resumes(tmp_path, capsys):
    sweep = tmp_path / "sweep.toml"
    sweep.write_text(SWEEP)
    out = tmp_path / "r.parquet"
    finished = False
    for kind, count, delay, workers in POINTS:
        status, err = _attempt(sweep, out, kind, count, delay, workers)
        what = (f"SIGINT after {kind} {count} + {delay} s (workers {workers}): exit "
                f"{status}: {err!r}")
        assert "Traceback" not in err, what
        if status == 130:
            assert err.strip().splitlines() == ["umodel sweep: interrupted"], what
            assert finished or not out.exists(), what
        else:
            # it finished first: the summary line is out (a signal that then comes as
            # the interpreter exits ends it by SIGINT, the table already whole)
            assert status in (0, -signal.SIGINT) and out.exists(), what
            assert err.startswith("16 runs (") and len(err.splitlines()) == 1, what
            finished = True
        # nothing half-written is left: every part is a whole parquet file
        for f in parts_dir(out).glob("part-*.parquet"):
            pd.read_parquet(f)
    assert cli(["sweep", str(sweep), "--out", str(out), "--workers", "0", "--engine",
                "python", "--no-progress"]) == 0
    clean = tmp_path / "clean.parquet"
    assert cli(["sweep", str(sweep), "--out", str(clean), "--workers", "0", "--engine",
                "python", "--no-progress"]) == 0
    capsys.readouterr()
    _same(pd.read_parquet(out), pd.read_parquet(clean))
