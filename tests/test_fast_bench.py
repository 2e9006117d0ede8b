"""``umodel bench``: the JSON object's keys and the error policy (no speed targets here)."""

from __future__ import annotations

import json

from umodel.cli.main import main

KEYS = ("controller_step_us_p50", "controller_step_us_p99", "closed_loop_steps_per_s",
        "batch_steps_per_s", "batch_size", "machine", "reference_steps_per_s",
        "speedup_vs_reference", "python_control", "padasip_nlms")


def test_bench_json_has_the_figures(capsys):
    code = main(["bench", "--json", "--no-compile", "--steps", "150", "--batch", "2",
                 "--compare-steps", "10", "--rounds", "2"])
    assert code == 0
    out = json.loads(capsys.readouterr().out)
    for k in KEYS:
        assert k in out, k
    assert out["batch_size"] == 2
    for k in ("controller_step_us_p50", "closed_loop_steps_per_s", "batch_steps_per_s"):
        assert out[k] > 0
    assert out["controller_step_us_p99"] >= out["controller_step_us_p50"]
    assert out["machine"]["numba"] and out["machine"]["cores"] >= 1
    # the reported step is the best of the interleaved rounds
    assert len(out["controller_step_us_p50_rounds"]) == 2
    assert out["controller_step_us_p50"] == min(out["controller_step_us_p50_rounds"])
    assert out["controller_step_specialised_us_p50"] == min(
        out["specialised"]["step_us_p50_rounds"])
    # padasip's update is timed in the controller's loop and back to back, and each
    # ratio divides the reported step by its own figure
    pa = out["padasip_nlms"]
    assert len(pa["tight_update_us_p50_rounds"]) == 2
    assert out["controller_step_over_padasip_nlms_update"] == (
        out["controller_step_us_p50"] / pa["update_us_p50"])
    assert out["controller_step_over_padasip_nlms_tight_update"] == (
        out["controller_step_us_p50"] / pa["tight_update_us_p50"])


def test_bench_bad_argument_is_a_config_error(capsys):
    assert main(["bench", "--steps", "0"]) == 2
    assert "--steps" in capsys.readouterr().err
    assert main(["bench", "--rounds", "0"]) == 2
    assert "--rounds" in capsys.readouterr().err
