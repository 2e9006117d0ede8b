"""``umodel reproduce --quick``: every output file, the summary's shape, and bad input."""

import csv
import json

import numpy as np

from umodel.cli.main import main as cli_main
from umodel.experiments.section6 import step_metrics

REQUIRED = {"plant", "controller", "load", "rmse", "relative_rmse", "max_abs_error"}


def test_reproduce_quick_writes_everything(tmp_path, capsys):
    out = tmp_path / "out"
    assert cli_main(["reproduce", "--quick", "--no-progress", "--out", str(out)]) == 0
    for k in range(5, 11):
        assert (out / f"fig{k}.png").stat().st_size > 10_000
    assert (out / "workspace.png").exists()
    s = json.loads((out / "summary.json").read_text())
    for k in range(5, 11):
        obj = s[f"fig{k}"]
        assert REQUIRED <= set(obj)
        assert len(obj["rmse"]) == 2
        assert all(v is None or np.isfinite(v) for v in obj["rmse"])
    assert s["fig5"]["plant"] == s["fig8"]["plant"] == "robot-arm"
    assert (s["fig5"]["load"], s["fig7"]["load"]) == ("none", "strings")
    assert s["fig9"]["plant"] == "heat-exchanger"
    assert "tip_rmse_mm" in s["fig6"]
    comp = s["comparison"]["paper_umodel"]
    assert comp["rmse_no_load"] == s["fig6"]["rmse"]
    assert comp["pid_rmse_strings"] == s["fig7"]["rmse"]
    rows = list(csv.DictReader(open(out / "metrics.csv")))
    assert {r["experiment"] for r in rows} >= {f"fig{k}" for k in range(5, 11)}
    assert {"rmse", "iae", "overshoot_pct", "settling_time_s"} <= set(rows[0])
    assert "| fig5 |" in (out / "metrics.md").read_text()


def test_reproduce_bad_out_is_exit_2(tmp_path, capsys):
    f = tmp_path / "file"
    f.write_text("x")
    assert cli_main(["reproduce", "--quick", "--out", str(f)]) == 2
    assert "--out" in capsys.readouterr().err


def test_step_metrics_on_a_known_response():
    # a first-order response y = r (1 - exp(-t/tau)) to a unit step at t = 1 s, dt = 0.01:
    # no overshoot; within 5 % after tau ln 20 = 0.2996 s for tau = 0.1
    dt, tau = 0.01, 0.1
    t = np.arange(300) * dt
    r = np.where(t >= 1.0, 1.0, 0.0)[:, None]
    y = np.where(t >= 1.0, 1 - np.exp(-(t - 1.0) / tau), 0.0)[:, None]
    m = step_metrics(r, y, dt, 0)
    assert m["overshoot_pct"] == [0.0]
    assert abs(m["settling_time_s"][0] - tau * np.log(20)) <= dt
    y2 = y.copy()
    y2[150] = 1.3
    assert np.isclose(step_metrics(r, y2, dt, 0)["overshoot_pct"][0], 30.0)
