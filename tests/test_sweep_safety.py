"""Sweeps keep what is not theirs, and stay within bounds (docs/sweeps.md).

``--out`` resumes only from a table of the same sweep (its identity is in the parquet
metadata); any other file is refused unless ``--force``. Grid size, workers and batch
size are bounded; the dashboard listens on the loopback address unless asked.
"""

from __future__ import annotations

import textwrap

import pytest

pd = pytest.importorskip("pandas")
pq = pytest.importorskip("pyarrow.parquet")
pytest.importorskip("distributed")

from umodel.cli.main import main as cli  # noqa: E402
from umodel.errors import ConfigError  # noqa: E402
from umodel.sweep import expand, load_sweep, parse_sweep  # noqa: E402
from umodel.sweep.grid import MAX_RUNS, MAX_RUNS_LIMIT  # noqa: E402
from umodel.sweep.table import IDENTITY_KEY, file_identity, parts_dir, write_part  # noqa: E402

SWEEP = textwrap.dedent("""
    [base]
    steps = 120
    seed = 0
    [base.plant]
    type = "heat-exchanger"
    noise_snr_db = 20
    [base.reference]
    type = "reachable-steps"
    hold = 40
    [base.controller]
    estimator = "nlms"
    learning_rate = 0.5
    excitation_steps = 40
    [grid]
    "controller.learning_rate" = [0.5, 1.5]
    seed = [0, 1]
""")

QUICK = ("--workers", "0", "--engine", "python", "--no-progress")


@pytest.fixture()
def sweep_file(tmp_path):
    f = tmp_path / "sweep.toml"
    f.write_text(SWEEP)
    return f


def _sweep(capsys, *args):
    capsys.readouterr()
    status = cli(["sweep", *map(str, args)])
    out, err = capsys.readouterr()
    return status, out, err


def _refused(status, err, key="--out"):
    assert status == 2, err
    lines = err.strip().splitlines()
    assert len(lines) == 1 and f"error: {key}:" in lines[0], err
    return lines[0]


def test_an_unrelated_parquet_file_is_refused_unless_force(sweep_file, tmp_path, capsys):
    out = tmp_path / "r.parquet"
    pd.DataFrame({"a": [1, 2, 3]}).to_parquet(out)
    before = out.read_bytes()
    line = _refused(*_sweep(capsys, sweep_file, "--out", out, *QUICK)[::2])
    assert "not this sweep's" in line and "--force" in line
    assert out.read_bytes() == before
    assert not parts_dir(out).exists()
    status, _, err = _sweep(capsys, sweep_file, "--out", out, *QUICK, "--force")
    assert status == 0, err
    table = pq.read_table(out)
    assert table.num_rows == 4 and "a" not in table.column_names
    assert file_identity(out) == load_sweep(sweep_file).identity


def test_a_file_that_is_not_parquet_is_refused(sweep_file, tmp_path, capsys):
    out = tmp_path / "r.parquet"
    out.write_text("my notes")
    _refused(*_sweep(capsys, sweep_file, "--out", out, *QUICK)[::2])
    assert out.read_text() == "my notes"


def test_own_results_resume_and_another_sweeps_are_refused(sweep_file, tmp_path, capsys):
    out = tmp_path / "r.parquet"
    status, _, err = _sweep(capsys, sweep_file, "--out", out, *QUICK)
    assert status == 0 and "4 run now" in err, err
    first = out.read_bytes()
    # the same sweep again, and with one more value on an axis: only new runs are made
    status, _, err = _sweep(capsys, sweep_file, "--out", out, *QUICK)
    assert status == 0 and "0 run now, 4 from an earlier attempt" in err, err
    bigger = sweep_file.with_name("bigger.toml")
    bigger.write_text(SWEEP.replace("seed = [0, 1]", "seed = [0, 1, 2]"))
    status, _, err = _sweep(capsys, bigger, "--out", out, *QUICK)
    assert status == 0 and "2 run now, 4 from an earlier attempt" in err, err
    # another base configuration is another sweep: its table is kept
    other = sweep_file.with_name("other.toml")
    other.write_text(SWEEP.replace("steps = 120", "steps = 130"))
    kept = out.read_bytes()
    assert kept != first
    _refused(*_sweep(capsys, other, "--out", out, *QUICK)[::2])
    assert out.read_bytes() == kept


def test_parts_of_another_sweep_are_refused(sweep_file, tmp_path, capsys):
    out = tmp_path / "r.parquet"
    folder = parts_dir(out)
    write_part(folder, [{"run_id": "0123456789abcdef", "error": None}], "ffffffffffffffff")
    line = _refused(*_sweep(capsys, sweep_file, "--out", out, *QUICK)[::2])
    assert "part files of another sweep" in line
    assert len(list(folder.glob("part-*.parquet"))) == 1
    status, _, err = _sweep(capsys, sweep_file, "--out", out, *QUICK, "--force")
    assert status == 0, err
    assert not folder.exists()


def test_a_users_file_in_the_parts_folder_survives(sweep_file, tmp_path, capsys):
    out = tmp_path / "r.parquet"
    folder = parts_dir(out)
    folder.mkdir()
    (folder / "notes.txt").write_text("mine")
    status, _, err = _sweep(capsys, sweep_file, "--out", out, *QUICK)
    assert status == 0, err
    assert sorted(p.name for p in folder.iterdir()) == ["notes.txt"]


def test_identity_is_in_the_table_and_the_parts(sweep_file, tmp_path):
    spec = load_sweep(sweep_file)
    assert len(spec.identity) == 16
    # the grid's values are not part of it (a larger grid resumes), its paths and the
    # base are
    data = {"base": spec.base, "grid": {"seed": [5, 6]}}
    assert parse_sweep(data).identity != spec.identity
    data["grid"] = {"controller.learning_rate": [0.1], "seed": [9]}
    assert parse_sweep(data).identity == spec.identity
    part = write_part(tmp_path / "p", [{"run_id": "x", "error": None}], spec.identity)
    assert pq.read_schema(part).metadata[IDENTITY_KEY.encode()] == spec.identity.encode()


# ----------------------------------------------------------------- bounds
def test_a_grid_of_a_million_runs_needs_max_runs(sweep_file, tmp_path, capsys):
    big = tmp_path / "big.toml"
    big.write_text(SWEEP.replace("seed = [0, 1]", "seed = [" + ", ".join(
        map(str, range(1000))) + "]").replace('[0.5, 1.5]', "[" + ", ".join(
            f"{0.001 * (k + 1):.3f}" for k in range(1000)) + "]"))
    line = _refused(*_sweep(capsys, big, "--out", tmp_path / "r.parquet", *QUICK)[::2],
                    key="grid")
    assert "1000 x 1000 = 1000000 runs" in line and "--max-runs 1000000" in line
    assert not (tmp_path / "r.parquet").exists()
    spec = load_sweep(sweep_file)
    with pytest.raises(ConfigError) as exc:
        expand(spec, max_runs=3)
    assert exc.value.path == "grid"
    assert len(expand(spec, max_runs=4)) == 4
    assert MAX_RUNS < MAX_RUNS_LIMIT


@pytest.mark.parametrize("option,value", [
    ("--workers", "1000000"), ("--workers", "-1"), ("--batch-size", "0"),
    ("--batch-size", "100000000"), ("--max-runs", "0"), ("--max-runs", str(10 ** 12)),
    ("--dashboard-address", "tcp://0.0.0.0:8787"), ("--dashboard-address", "nowhere"),
])
def test_options_out_of_bounds_are_refused(option, value, sweep_file, tmp_path, capsys):
    out = tmp_path / "r.parquet"
    _refused(*_sweep(capsys, sweep_file, "--out", out, option, value)[::2], key=option)
    assert not out.exists() and not parts_dir(out).exists()


class _Stop(Exception):
    pass


@pytest.mark.parametrize("args,address", [
    ((), "127.0.0.1:0"), (("--dashboard-address", "0.0.0.0:8788"), "0.0.0.0:8788")])
def test_the_dashboard_listens_on_loopback_unless_asked(args, address, sweep_file, tmp_path,
                                                        capsys, monkeypatch):
    import distributed
    seen = {}

    def fake_cluster(**kwargs):
        seen.update(kwargs)
        raise _Stop

    monkeypatch.setattr(distributed, "LocalCluster", fake_cluster)
    with pytest.raises(_Stop):
        cli(["sweep", str(sweep_file), "--out", str(tmp_path / "r.parquet"), "--workers",
             "1", "--engine", "python", "--no-progress", "--debug", *args])
    assert seen["dashboard_address"] == address and seen["host"] == "127.0.0.1"
