"""Running sweeps: rows against single runs, resume, an external Dask scheduler, the map.

Needs the ``sweep`` extra (dask.distributed, pandas, pyarrow); skipped without it.
"""

from __future__ import annotations

import json
import math
import textwrap

import numpy as np
import pytest

pd = pytest.importorskip("pandas")
pytest.importorskip("pyarrow")
distributed = pytest.importorskip("distributed")

from umodel.cli.main import main as cli  # noqa: E402
from umodel.config import parse_config, run_config as run  # noqa: E402
from umodel.sweep import expand, load_sweep  # noqa: E402
from umodel.sweep import runner as runner_mod  # noqa: E402
from umodel.sweep.runner import run_sweep  # noqa: E402
from umodel.sweep.table import parts_dir  # noqa: E402

SWEEP = textwrap.dedent("""
    [base]
    steps = 150
    seed = 0
    [base.plant]
    type = "heat-exchanger"
    noise_snr_db = 20
    [base.reference]
    type = "reachable-steps"
    hold = 50
    [base.controller]
    estimator = "nlms"
    learning_rate = 0.5
    excitation_steps = 60
    [grid]
    "controller.learning_rate" = [0.5, 1.5]
    seed = [0, 1]
""")

#: columns that legitimately differ between two executions of the same run
VOLATILE = ("seconds",)


@pytest.fixture()
def sweep_file(tmp_path):
    f = tmp_path / "sweep.toml"
    f.write_text(SWEEP)
    return f


@pytest.fixture(scope="module")
def local_table(tmp_path_factory):
    """The sweep on the default local Dask cluster (worker processes)."""
    d = tmp_path_factory.mktemp("local")
    (d / "sweep.toml").write_text(SWEEP)
    out = d / "r.parquet"
    assert cli(["sweep", str(d / "sweep.toml"), "--out", str(out), "--workers", "1",
                "--engine", "python", "--no-progress"]) == 0
    assert not parts_dir(out).exists()
    return pd.read_parquet(out)


def _toml(data: dict, prefix: str = "") -> str:
    """A TOML text of a run configuration (scalars, lists, nested tables)."""
    scalars = [f"{k} = {json.dumps(v)}" for k, v in data.items() if not isinstance(v, dict)]
    text = (f"[{prefix}]\n" if prefix else "") + "\n".join(scalars) + "\n"
    for k, v in data.items():
        if isinstance(v, dict):
            text += _toml(v, f"{prefix}.{k}" if prefix else k)
    return text


def _same_tables(a, b):
    assert list(a.columns) == list(b.columns)
    assert len(a) == len(b)
    for c in a.columns:
        if c in VOLATILE:
            continue
        for x, y in zip(a[c], b[c]):
            if isinstance(x, float) and math.isnan(x):
                assert isinstance(y, float) and math.isnan(y), c
            else:
                assert x == y, (c, x, y)


def test_rows_equal_single_runs_of_simulate(local_table, tmp_path, capsys):
    """Each row carries what ``umodel simulate --json`` prints for its configuration."""
    capsys.readouterr()
    table = local_table
    assert len(table) == 4
    assert list(table["run_index"]) == [0, 1, 2, 3]
    assert list(table["controller.learning_rate"]) == [0.5, 0.5, 1.5, 1.5]
    assert list(table["seed"]) == [0, 1, 0, 1]
    for _, row in table.iterrows():
        cfg_file = tmp_path / f"run{row['run_index']}.toml"
        cfg_file.write_text(_toml(json.loads(row["config"])))
        assert cli(["simulate", str(cfg_file), "--json", "--engine", "python"]) == 0
        single = json.loads(capsys.readouterr().out)
        for key, value in single.items():
            if key in VOLATILE:
                continue
            if isinstance(value, list):
                for i, v in enumerate(value):
                    got = row[f"{key}_{i}"]
                    assert (v is None and (got is None or math.isnan(got))) or got == v, key
            elif value is None:
                assert row[key] is None or (isinstance(row[key], float)
                                            and math.isnan(row[key])), key
            else:
                assert row[key] == value, key
        # NLMS: mu = lr * eta exactly, so mu/eta is the learning rate
        assert row["mu_over_eta"] == row["learning_rate"]
        assert row["mu_over_eta_median"] == pytest.approx(row["learning_rate"], rel=1e-12)
        assert row["rate_bound_fraction"] == row["learning_rate"] / 2
        assert row["engine"] == "python" and pd.isna(row["error"])


def test_external_scheduler_gives_the_same_table(local_table, sweep_file, tmp_path,
                                                 capsys):
    remote = tmp_path / "remote.parquet"
    inproc = tmp_path / "inproc.parquet"
    assert cli(["sweep", str(sweep_file), "--out", str(inproc), "--workers", "0",
                "--engine", "python", "--no-progress"]) == 0
    _same_tables(local_table, pd.read_parquet(inproc))
    with distributed.LocalCluster(n_workers=1, threads_per_worker=2, processes=False,
                                  protocol="tcp", host="127.0.0.1",
                                  dashboard_address=":0") as cluster:
        address = cluster.scheduler_address
        assert address.startswith("tcp://127.0.0.1:")
        assert cli(["sweep", str(sweep_file), "--out", str(remote), "--scheduler", address,
                    "--engine", "python", "--batch-size", "1", "--no-progress"]) == 0
    capsys.readouterr()
    _same_tables(local_table, pd.read_parquet(remote))


def test_fast_engine_rows_are_what_the_fast_path_returns(local_table, sweep_file, tmp_path):
    """With ``umodel.fast`` present, a row holds the summary of ``umodel.engine.run``.

    (How closely the fast path agrees with the reference is tested with it, in
    ``tests/test_fast.py``; here only that the sweep hands over its results unchanged.)"""
    pytest.importorskip("umodel.fast")
    from umodel import engine
    out = tmp_path / "fast.parquet"
    assert cli(["sweep", str(sweep_file), "--out", str(out), "--workers", "0",
                "--engine", "fast", "--batch-size", "1", "--no-progress"]) == 0
    table = pd.read_parquet(out)
    assert set(table["engine"]) == {"fast"}
    assert list(table["run_id"]) == list(local_table["run_id"])
    for _, row in table.iterrows():
        single = engine.run(parse_config(json.loads(row["config"])), "auto").summary()
        for key, value in single.items():
            if key in VOLATILE:
                continue
            values = value if isinstance(value, list) else [value]
            names = [f"{key}_{i}" for i in range(len(value))] if isinstance(value, list) \
                else [key]
            for name, v in zip(names, values):
                assert (v is None and pd.isna(row[name])) or row[name] == v, name


def test_unreachable_scheduler_exits_1(sweep_file, tmp_path, capsys, monkeypatch):
    monkeypatch.setattr(runner_mod, "CONNECT_TIMEOUT_S", 1.0)
    import socket
    with socket.socket() as s:  # a port held (nobody else takes it) and not listened on
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
        out = tmp_path / "r.parquet"
        rc = cli(["sweep", str(sweep_file), "--out", str(out), "--scheduler",
                  f"tcp://127.0.0.1:{port}", "--no-progress"])
    assert rc == 1
    err = capsys.readouterr().err
    assert "scheduler" in err and "Traceback" not in err
    assert not out.exists()


@pytest.mark.parametrize("address", ["notanaddress", "tcp://127.0.0.1", "udp://127.0.0.1:8786",
                                     "tcp://127.0.0.1:70000"])
def test_malformed_scheduler_address_exits_2(address, sweep_file, tmp_path, capsys):
    """Not an address at all is an option error, before anything connects or runs."""
    out = tmp_path / "r.parquet"
    rc = cli(["sweep", str(sweep_file), "--out", str(out), "--scheduler", address,
              "--no-progress"])
    err = capsys.readouterr().err
    assert rc == 2 and err.startswith("umodel sweep: error: --scheduler: ") and \
        len(err.strip().splitlines()) == 1, err
    assert not out.exists() and not parts_dir(out).exists()


def test_interrupted_sweep_resumes_without_rerunning(sweep_file, tmp_path, monkeypatch):
    runs = expand(load_sweep(sweep_file))
    out = tmp_path / "r.parquet"
    real_batch = runner_mod.run_batch
    calls = []

    def interrupted(items, engine="auto"):
        if len(calls) == 2:
            raise KeyboardInterrupt
        calls.append([rid for rid, _ in items])
        return real_batch(items, engine)

    monkeypatch.setattr(runner_mod, "run_batch", interrupted)
    with pytest.raises(KeyboardInterrupt):
        run_sweep(runs, out, workers=0, batch_size=1, engine="python", progress=False)
    assert not out.exists()
    first = pd.concat([pd.read_parquet(f) for f in parts_dir(out).glob("part-*.parquet")])
    assert sorted(first["run_id"]) == sorted(r.run_id for r in runs[:2])

    done = []
    monkeypatch.setattr(runner_mod, "run_batch",
                        lambda items, engine="auto": done.extend(i for i, _ in items)
                        or real_batch(items, engine))
    report = run_sweep(runs, out, workers=0, batch_size=1, engine="python", progress=False)
    assert (report.total, report.ran, report.skipped) == (4, 2, 2)
    assert done == [r.run_id for r in runs[2:]]
    table = pd.read_parquet(out)
    assert list(table["run_id"]) == [r.run_id for r in runs]
    # the first two rows are the ones written before the interruption (same wall time)
    before = first.set_index("run_id")["seconds"]
    for rid, sec in zip(table["run_id"][:2], table["seconds"][:2]):
        assert sec == before[rid]
    assert not parts_dir(out).exists()
    # a rerun of a finished sweep takes its rows from the table and simulates nothing
    again = run_sweep(runs, out, workers=0, engine="python", progress=False)
    assert (again.ran, again.skipped) == (0, 4)
    _same_tables(pd.read_parquet(out), table)
    assert list(pd.read_parquet(out)["seconds"]) == list(table["seconds"])
    # --fresh runs everything again
    fresh = run_sweep(runs, out, workers=0, engine="python", progress=False, fresh=True)
    assert (fresh.ran, fresh.skipped) == (4, 0)


def test_part_rows_of_other_sweeps_are_ignored(sweep_file, tmp_path):
    runs = expand(load_sweep(sweep_file))
    out = tmp_path / "r.parquet"
    run_sweep(runs[:3], out, workers=0, engine="python", progress=False,
              consolidate_table=False)
    report = run_sweep(runs[1:], out, workers=0, engine="python", progress=False)
    assert (report.ran, report.skipped) == (1, 2)
    assert list(pd.read_parquet(out)["run_id"]) == [r.run_id for r in runs[1:]]


def test_lms_mu_over_eta_median_from_the_regressors(tmp_path):
    """For LMS, mu/eta = lr * ||phi||^2 (Eq. 25): the median from the regressors."""
    sweep = tmp_path / "lms.toml"
    sweep.write_text(SWEEP.replace('estimator = "nlms"', 'estimator = "lms"')
                     .replace("[0.5, 1.5]", "[0.001]").replace("seed = [0, 1]", "seed = [2]"))
    runs = expand(load_sweep(sweep))
    out = tmp_path / "lms.parquet"
    run_sweep(runs, out, workers=0, engine="python", progress=False)
    row = pd.read_parquet(out).iloc[0]
    res = run(parse_config(runs[0].data), record_parameters=True)
    # phi(t) predicts y(t+1) and is the regressor of the update at t+1
    updated = res.flags["updated"][1:]
    n2 = np.sum(res.regressors[:-1] ** 2, axis=1)[updated]
    expected = np.median(0.001 * np.repeat(n2, res.mu.shape[1]))
    assert row["mu_over_eta_median"] == pytest.approx(expected, rel=1e-9)
    assert row["mu_over_eta"] == row["mu_over_eta_median"]
    assert math.isnan(row["rate_bound_fraction"])


def test_a_run_that_raises_is_a_row_with_its_reason(sweep_file, tmp_path, monkeypatch,
                                                    capsys):
    real = runner_mod.resolve_engine

    def flaky(name="auto"):
        fn, label = real("python")

        def run_or_fail(cfg):
            if cfg.seed == 1:
                raise FloatingPointError("boom")
            return fn(cfg)
        return run_or_fail, label

    monkeypatch.setattr(runner_mod, "resolve_engine", flaky)
    out = tmp_path / "r.parquet"
    assert cli(["sweep", str(sweep_file), "--out", str(out), "--workers", "0",
                "--no-progress"]) == 1
    assert "2 of 4 runs raised" in capsys.readouterr().err
    table = pd.read_parquet(out)
    assert list(table["error"].isna()) == [True, False, True, False]
    assert table["error"][1] == "FloatingPointError: boom"
    assert math.isnan(table["rmse_0"][1])
    # started again, only the runs that raised are tried again
    monkeypatch.setattr(runner_mod, "resolve_engine", real)
    report = run_sweep(expand(load_sweep(sweep_file)), out, workers=0, progress=False)
    assert (report.ran, report.skipped, report.failed) == (2, 2, 0)
    assert pd.read_parquet(out)["error"].isna().all()


def test_plot_sweep_writes_the_map(sweep_file, tmp_path, capsys):
    out = tmp_path / "r.parquet"
    assert cli(["sweep", str(sweep_file), "--out", str(out), "--workers", "0",
                "--engine", "python", "--no-progress"]) == 0
    fig = tmp_path / "map.png"
    assert cli(["plot-sweep", str(out), "--out", str(fig)]) == 0
    assert fig.stat().st_size > 10_000
    assert cli(["plot-sweep", str(sweep_file)]) == 2  # not a parquet table
    assert "not a readable parquet table" in capsys.readouterr().err


def test_map_cells_aggregate_by_rate_and_snr():
    from umodel.sweep.plot import map_cells
    df = pd.DataFrame({
        "estimator": ["nlms"] * 5, "learning_rate": [0.5, 0.5, 0.5, 3.0, 3.0],
        "noise_snr_db": [20.0, 20.0, 20.0, 20.0, None], "mu_over_eta": [0.5, 0.5, 0.5, 3, 3],
        "diverged": [False, False, True, True, False],
        "relative_rmse_0": [0.1, 0.3, None, None, 0.2],
        "relative_rmse_1": [0.3, 0.5, None, None, 0.4], "error": [None] * 5})
    cells = {(c["x"], c["snr"]): c for c in map_cells(df)}
    # medians over runs of the mean over outputs: (0.2, 0.4) -> 0.3; diverged left out
    assert cells[(0.5, 20.0)]["rel_rmse"] == pytest.approx(0.3)
    assert (cells[(0.5, 20.0)]["diverged"], cells[(0.5, 20.0)]["runs"]) == (1, 3)
    assert math.isnan(cells[(3.0, 20.0)]["rel_rmse"])
    assert cells[(3.0, math.inf)]["rel_rmse"] == pytest.approx(0.3)


@pytest.mark.parametrize("signame", ["SIGINT", "SIGTERM"])
def test_ctrl_c_on_a_local_cluster_is_one_line(signame, tmp_path):
    """Ctrl-C in a terminal signals the whole process group, the local cluster's worker
    processes included; ``kill PID`` sends SIGTERM to the command alone. Either ends the
    sweep with exit 130 and the one line of the error policy, no worker's traceback, and
    keeps the parts written for a restart."""
    import os
    import signal
    import subprocess
    import sys
    import time

    grid = SWEEP.replace('seed = [0, 1]', 'seed = [0, 1, 2, 3, 4, 5, 6, 7]').replace(
        "steps = 150", "steps = 300")
    f = tmp_path / "sweep.toml"
    f.write_text(grid)
    out = tmp_path / "r.parquet"
    p = subprocess.Popen([sys.executable, "-m", "umodel", "sweep", str(f), "--out", str(out),
                          "--workers", "2", "--engine", "python", "--batch-size", "1",
                          "--no-progress"], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                         text=True, start_new_session=True,
                         # SIGINT may be ignored in a background job: the default back
                         preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
    try:
        deadline = time.monotonic() + 120
        while time.monotonic() < deadline and p.poll() is None:
            # a finished part, not the temporary file of one being written (which an
            # interrupt removes)
            if parts_dir(out).exists() and any(parts_dir(out).glob("part-*.parquet")):
                break                                  # the workers are running runs
            time.sleep(0.2)
        assert p.poll() is None, p.communicate()[1]
        if signame == "SIGINT":
            os.killpg(p.pid, signal.SIGINT)
        else:
            os.kill(p.pid, signal.SIGTERM)
        _, err = p.communicate(timeout=60)
    finally:
        if p.poll() is None:
            os.killpg(p.pid, signal.SIGKILL)
            p.wait(timeout=10)
    assert p.returncode == 130, err
    assert err.strip().splitlines() == ["umodel sweep: interrupted"], err
    assert not out.exists() and any(parts_dir(out).glob("part-*.parquet")), err


def test_map_title_says_what_the_map_leaves_out():
    """RLS rows (no mu) and rows that raised are not on the map, and grid axes other than
    the rate and the SNR are pooled into the cells: the title says both."""
    from umodel.sweep.plot import _left_out_note
    df = pd.DataFrame({
        "estimator": ["nlms", "nlms", "rls", "nlms"], "learning_rate": [0.5, 0.5, 0.9, 1.0],
        "noise_snr_db": [20.0] * 4, "mu_over_eta": [0.5, 0.5, np.nan, np.nan],
        "diverged": [False] * 4, "seed": [0, 1, 0, 0], "controller.degree": [3, 3, 3, 3],
        "grid.steps": [300, 500, 300, 300], "steps": [300, 500, 300, 300],
        "error": [None, None, None, "ValueError: boom"]})
    note = _left_out_note(df, plotted=2)
    assert "2 left out (1 rls, 1 that raised)" in note
    # a grid over steps is the column grid.steps; the bare steps is the summary's own
    assert "pooled in each cell: seed (2 values), grid.steps (2 values)" in note
    assert note.count("steps") == 1 and "degree" not in note
    assert _left_out_note(df.iloc[:1], plotted=1) == ""


def test_the_kernels_are_prepared_once_here_before_the_workers_start(sweep_file, tmp_path,
                                                                      capsys, monkeypatch):
    """With the compiled engine and local workers, the command compiles (or loads) the
    controller kernels itself before the runs start, with its line on a first use, so
    that the workers load them instead of each compiling behind a bar at 0%. Not for
    ``--engine python``, and not for an external scheduler (other machines' caches). The
    line is said here, as on a first use."""
    import umodel.fast
    calls, real = [], umodel.fast.prepare

    def prepare(names, notify=None, stream=None):    # (the runs call it too, silently)
        if notify is not None:
            calls.append(tuple(names))
            notify("compiling the controller kernels once, about 14 s (cached for later "
                   "runs)")
        return real(names)

    monkeypatch.setattr(umodel.fast, "prepare", prepare)
    out = tmp_path / "r.parquet"
    assert cli(["sweep", str(sweep_file), "--out", str(out), "--workers", "0",
                "--no-progress"]) == 0
    err = capsys.readouterr().err.strip().splitlines()
    assert calls == [("closed_loop",)]
    assert err[0] == ("umodel sweep: compiling the controller kernels once, about 14 s "
                      "(cached for later runs)") and err[-1].startswith("4 runs ("), err
    assert cli(["sweep", str(sweep_file), "--out", str(tmp_path / "p.parquet"),
                "--workers", "0", "--engine", "python", "--no-progress"]) == 0
    assert calls == [("closed_loop",)]
