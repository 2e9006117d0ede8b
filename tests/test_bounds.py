"""Bounded input everywhere (docs/contract.md section 3): every number, size and file is
checked at the edge, so a wrong or hostile configuration ends with exit status 2 and one
line naming the key, never an OverflowError, a MemoryError, a hang or a garbage result.

Each case runs the command in-process (``run_cli``) unless the point is the process
itself (a FIFO must not block it).
"""

from __future__ import annotations

import copy
import os

import numpy as np
import pytest

from conftest import run_cli_subprocess, write_toml
from umodel.config import parse_config
from umodel.config.run import (MAX_FILE_BYTES, MAX_STEPS, read_toml, steady_state_range)
from umodel.errors import ConfigError

HEAT = {"steps": 200, "seed": 0,
        "plant": {"type": "heat-exchanger", "noise_snr_db": 20},
        "reference": {"type": "reachable-steps", "hold": 50}}
ARM = {"steps": 100, "plant": {"type": "robot-arm"},
       "reference": {"type": "workspace-steps", "hold_s": 4.0}}
UMODEL = {"steps": 60, "plant": {"type": "umodel", "c0": [0.2, -0.1],
                                 "a": [[[0.5, 0.1], [0.0, 0.4]]],
                                 "coefficients": [[[1.0, 0.3], [0.2, 0.8]],
                                                  [[0.3, 0.0], [0.0, -0.2]]],
                                 "u_min": [-1.0, -1.0], "u_max": [1.0, 1.0]},
          "reference": {"type": "reachable-steps", "hold": 20}}
HAMMERSTEIN = {"steps": 60, "plant": {"type": "hammerstein",
                                      "poly": [[0.0, 1.0, 0.2], [0.1, 0.5, -0.1]],
                                      "a": [[[0.4, 0.0], [0.1, 0.3]]],
                                      "b": [[[1.0, 0.2], [0.0, 0.8]]],
                                      "u_min": [-1.0, 0.0], "u_max": [1.0, 2.0]},
               "reference": {"type": "steps", "levels": [[0.5, 0.8]], "hold": 20}}

HUGE = 10 ** 400        # ``1`` followed by 400 zeros: an integer past the float range


def _with(base: dict, path: str, value) -> dict:
    """A copy of ``base`` with the dotted ``path`` set to ``value``."""
    data = copy.deepcopy(base)
    *heads, last = path.split(".")
    node = data
    for h in heads:
        node = node.setdefault(h, {})
    node[last] = value
    return data


def _toml_value(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, str):
        return '"' + v + '"'
    if isinstance(v, list):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    return repr(v) if isinstance(v, float) else str(v)


def _toml(data: dict, prefix: str = "") -> str:
    """TOML text of a configuration (scalars and lists, nested tables)."""
    lines = [f"[{prefix}]"] if prefix else []
    lines += [f"{k} = {_toml_value(v)}" for k, v in data.items() if not isinstance(v, dict)]
    text = "\n".join(lines) + "\n"
    for k, v in data.items():
        if isinstance(v, dict):
            text += _toml(v, f"{prefix}.{k}" if prefix else k)
    return text


def _one_line_error(status, out, err, key):
    assert status == 2, err
    assert out == ""
    lines = err.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in err, err
    assert lines[0].startswith("umodel "), err
    assert f"error: {key}:" in lines[0], err
    return lines[0]


def _refused(data, key, run_cli, tmp_path, *extra):
    cfg = write_toml(tmp_path, _toml(data))
    return _one_line_error(*run_cli("simulate", cfg, "--json", *extra), key)


# ------------------------------------------------- integers past the float range
@pytest.mark.parametrize("base,path,key", [
    (HEAT, "steps", "steps"),
    (HEAT, "seed", "seed"),
    (HEAT, "plant.cubic", "plant.cubic"),
    (HEAT, "plant.noise_snr_db", "plant.noise_snr_db"),
    (HAMMERSTEIN, "reference.hold", "reference.hold"),
    (ARM, "plant.l1", "plant.l1"),
    (ARM, "plant.sensor_seed", "plant.sensor_seed"),
])
def test_an_integer_past_the_float_range_names_its_key(base, path, key, run_cli, tmp_path):
    line = _refused(_with(base, path, HUGE), key, run_cli, tmp_path)
    assert "OverflowError" not in line and "401 digits" in line


def test_an_integer_past_the_float_range_in_a_list_names_its_element(run_cli, tmp_path):
    data = _with(HAMMERSTEIN, "plant.u_max", [1, HUGE])
    _refused(data, "plant.u_max[1]", run_cli, tmp_path)
    data = _with(HAMMERSTEIN, "reference.levels", [[0.5, 0.8], [HUGE, 0.1]])
    _refused(data, "reference.levels[1][0]", run_cli, tmp_path)


def test_an_integer_past_the_float_range_in_a_sweep_grid(run_cli, tmp_path):
    text = ("[base]\n" + _toml(HEAT).replace("[plant]", "[base.plant]")
            .replace("[reference]", "[base.reference]")
            + '[grid]\n"plant.cubic" = [24.201, ' + str(HUGE) + "]\n")
    f = write_toml(tmp_path, text, "sweep.toml")
    _one_line_error(*run_cli("sweep", f, "--out", tmp_path / "r.parquet", "--workers", "0"),
                    'grid."plant.cubic"[1]')
    assert not (tmp_path / "r.parquet").exists()


# ------------------------------------------ values whose derived quantities overflow
@pytest.mark.parametrize("base,path,value,key", [
    (HEAT, "plant.cubic", 1e200, "plant.cubic"),
    (HAMMERSTEIN, "plant.u_max", [1e308, 2.0], "plant.u_max[0]"),
    (HAMMERSTEIN, "reference.levels", [[1e308, 0.5]], "reference.levels[0][0]"),
    (UMODEL, "plant.coefficients", [[[1e308, 0.3], [0.2, 0.8]]], "plant.coefficients[0][0][0]"),
])
def test_sizes_near_the_float_range_are_refused(base, path, value, key, run_cli, tmp_path):
    """The run that once followed (``cubic = 1e200``: 200 of 200 samples rejected, rmse
    null, ``diverged: false``, exit 0) cannot start."""
    _refused(_with(base, path, value), key, run_cli, tmp_path)


def test_a_steady_state_that_overflows_names_the_plant_key():
    """Each number below the bound, their product past the float range: the reachable
    levels (and the noise level scaled to them) would be infinite."""
    data = _with(HAMMERSTEIN, "plant.poly", [[0.0, 1.0, 0.0, 0.0, 1e99], [0.1, 0.5, -0.1]])
    data["plant"]["u_max"] = [1e90, 2.0]
    data["reference"] = {"type": "reachable-steps", "hold": 20}
    with pytest.raises(ConfigError) as exc:
        parse_config(data)
    assert exc.value.path == "plant.poly" and "overflow" in str(exc.value)


def test_noise_level_of_a_huge_reference_is_finite():
    """sigma = sqrt(mean r^2 / 10^(S/10)) (docs/contract.md section 1): a constant reference
    of 1e200 at 20 dB has sigma = 1e200 / 10 = 1e199 exactly, though r^2 overflows."""
    from umodel.signals import noise_std
    r = np.full((50, 2), 1e200)
    r[:, 1] = 3.0
    np.testing.assert_allclose(noise_std(r, 20.0), [1e199, 0.3], rtol=1e-12)


# ------------------------------------------------------------ invalid results
class _Constant:
    """A controller that always gives the same input (no adaptation, no info)."""

    def __init__(self, u):
        self.u = np.asarray(u, float)

    def step(self, y, r_next):
        return self.u, None


def test_a_run_with_rejected_samples_is_invalid():
    """A non-finite measurement is ignored by the U-model IMC (``rejected``); a result
    that holds one is ``invalid`` even though nothing diverged."""
    from umodel.config import build
    from umodel.simulation import simulate
    b = build(parse_config(copy.deepcopy(UMODEL)))
    noise = np.zeros((60, 2))
    noise[30, 0] = np.inf
    res = simulate(b.plant, b.controller, b.reference, noise, 60, 10)
    s = res.summary()
    assert s["rejected_samples"] == 1 and s["diverged"] is False and s["invalid"] is True
    clean = simulate(b.plant, build(parse_config(copy.deepcopy(UMODEL))).controller,
                     b.reference, None, 60, 10).summary()
    assert clean["rejected_samples"] == 0 and clean["invalid"] is False


def test_a_run_with_non_finite_metrics_is_invalid():
    """An unstable plant (``y(t) = 1.5 y(t-1) + u(t-1)``) pushed off its rest leaves every
    bound (1e6 (1 + max |r|)) after about 40 samples (1.5^40 = 1.1e7), before a warm-up
    of 50 ends: no sample is left for the metrics, which are null, and the result is
    ``invalid`` as well as ``diverged``. The same plant left at rest is neither."""
    from umodel.plants import UModelPlant
    from umodel.simulation import simulate
    plant = UModelPlant(c0=np.zeros(1), a=np.array([[[1.5]]]),
                        coefficients=np.array([[[1.0]]]), u_min=-np.ones(1),
                        u_max=np.ones(1))
    r = np.zeros((61, 1))
    s = simulate(plant, _Constant([0.5]), r, None, 60, 50).summary()
    assert s["diverged"] is True and s["steps_run"] < 50
    assert s["rmse"] == [None] and s["invalid"] is True
    s = simulate(plant, _Constant([0.0]), r, None, 60, 50).summary()
    assert s["diverged"] is False and s["invalid"] is False


def test_simulate_exits_1_on_an_invalid_result(run_cli, tmp_path, monkeypatch):
    """The results are written (JSON on stdout, the log), then exit status 1 and one
    line saying why."""
    import umodel.engine as engine
    from umodel.config import build
    from umodel.simulation import simulate

    def poisoned(cfg, engine_name="auto", notify=None):
        b = build(cfg)
        noise = np.zeros((cfg.steps, 2))
        noise[::7, 1] = np.nan
        return simulate(b.plant, b.controller, b.reference, noise, cfg.steps, b.warmup)

    monkeypatch.setattr(engine, "run", poisoned)
    cfg = write_toml(tmp_path, _toml(UMODEL))
    log = tmp_path / "log.csv"
    status, out, err = run_cli("simulate", cfg, "--json", "--log", log)
    assert status == 1, err
    import json
    s = json.loads(out)
    assert s["invalid"] is True and s["rejected_samples"] == 9
    assert log.exists()
    assert err.strip().splitlines() == [
        "umodel simulate: failed: the run's results are invalid (9 of 60 measurements "
        "were not finite and were rejected)"]
    monkeypatch.undo()
    status, out, err = run_cli("simulate", cfg, "--json")
    assert status == 0 and json.loads(out)["invalid"] is False, err


# ------------------------------------------------------------ files and nesting
def test_nesting_3000_deep_is_one_line(run_cli, tmp_path):
    f = write_toml(tmp_path, "steps = 10\nx = " + "[" * 3000 + "]" * 3000 + "\n")
    line = _one_line_error(*run_cli("simulate", f), str(f))
    assert "nested" in line
    f = write_toml(tmp_path, "steps = 10\nx = " + "{a = " * 3000 + "1" + "}" * 3000 + "\n")
    assert "nested" in _one_line_error(*run_cli("simulate", f), str(f))
    deep = []
    for _ in range(3000):
        deep = [deep]
    with pytest.raises(ConfigError) as exc:
        parse_config(_with(HEAT, "plant.u_min", deep))
    assert exc.value.path.startswith("plant.u_min[0][0]") and "nested" in str(exc.value)


def test_a_config_that_is_not_a_regular_file_is_refused(run_cli, tmp_path):
    link = tmp_path / "zero.toml"
    link.symlink_to("/dev/zero")
    line = _one_line_error(*run_cli("simulate", link), str(link))
    assert "not a regular file (a character device)" in line
    assert "a folder" in _one_line_error(*run_cli("simulate", tmp_path), str(tmp_path))


def test_a_fifo_as_the_config_does_not_block(tmp_path):
    """Opening a FIFO waits for a writer unless asked not to: in its own process, with a
    generous timeout, so that a regression fails instead of hanging the suite."""
    fifo = tmp_path / "run.toml"
    os.mkfifo(fifo)
    status, out, err = run_cli_subprocess("simulate", fifo, timeout=120)
    _one_line_error(status, out, err, str(fifo))
    assert "a FIFO" in err


def test_a_config_past_the_size_bound_is_refused(run_cli, tmp_path):
    f = tmp_path / "big.toml"
    f.write_text("steps = 10\n" + "# padding\n" * (MAX_FILE_BYTES // 10 + 1))
    assert os.path.getsize(f) > MAX_FILE_BYTES
    assert "bytes" in _one_line_error(*run_cli("simulate", f), str(f))


# --------------------------------------------------------------- crash cases
@pytest.mark.parametrize("base,path,value,key", [
    (UMODEL, "controller", {"a0": "arx", "output_lags": 1_000_000}, "controller.output_lags"),
    (UMODEL, "controller", {"a0": "arx", "input_lags": 1_000_000}, "controller.input_lags"),
    (UMODEL, "controller", {"a0": "rbf", "rbf_neurons": 10 ** 9}, "controller.rbf_neurons"),
    (UMODEL, "controller", {"newton_max_iter": 10 ** 18}, "controller.newton_max_iter"),
    (UMODEL, "controller", {"degree": 10 ** 6}, "controller.degree"),
    (ARM, "plant.sensor_seed", -1, "plant.sensor_seed"),
    (ARM, "plant.dt", 1e-300, "plant.dt"),
    (ARM, "plant.l1", 1e308, "plant.l1"),
    (ARM, "plant.l1", 1e7, "plant.l1"),
    (ARM, "reference.hold_s", 1e308, "reference.hold_s"),
    (ARM, "reference.hold_s", 1e50, "reference.hold_s"),
    (ARM, "plant.string_stiffness_scale", 1e308, "plant.string_stiffness_scale"),
    (ARM, "steps", 10 ** 18, "steps"),
    (HEAT, "steps", 10 ** 9, "steps"),
    (HEAT, "steps", 10 ** 18, "steps"),
    (HAMMERSTEIN, "reference.hold", 10 ** 18, "reference.hold"),
])
def test_crash_cases_are_config_errors(base, path, value, key, run_cli, tmp_path):
    line = _refused(_with(base, path, value), key, run_cli, tmp_path)
    assert "Error" not in line.split(":", 2)[-1], line      # no exception's name in it


def test_strings_too_stiff_for_the_sample_name_the_strings(run_cli, tmp_path):
    """The sample is too long only because of the strings' stiffness: the message names
    ``string_stiffness_scale``, and the same arm without strings is fine."""
    data = _with(ARM, "plant.load", "strings")
    data["plant"]["string_stiffness_scale"] = 1e5
    line = _refused(data, "plant.string_stiffness_scale", run_cli, tmp_path)
    assert "strings' stiffness" in line
    data["plant"]["load"] = "none"
    parse_config(data)
    # a sample too long for the arm itself still names dt
    with pytest.raises(ConfigError) as exc:
        parse_config(_with(ARM, "plant.dt", 5.0))
    assert exc.value.path == "plant.dt"


def test_steps_override_is_bounded(run_cli, tmp_path):
    cfg = write_toml(tmp_path, _toml(UMODEL))
    _one_line_error(*run_cli("simulate", cfg, "--steps", 10 ** 12), "--steps")
    _one_line_error(*run_cli("simulate", cfg, "--steps", MAX_STEPS + 1), "--steps")
    _one_line_error(*run_cli("analyze", cfg, "--steps", 10 ** 12), "--steps")


def test_the_recorded_history_is_bounded():
    """``steps x p x n`` parameters are recorded; a model of 100 output lags over 10^6
    steps would hold 2 x 10^6 x 200+ values: refused, naming ``steps``."""
    data = _with(UMODEL, "controller", {"a0": "arx", "output_lags": 100})
    data["steps"] = MAX_STEPS
    data["reference"]["hold"] = 1000
    with pytest.raises(ConfigError) as exc:
        parse_config(data)
    assert exc.value.path == "steps" and "values" in str(exc.value)
    data["steps"] = 3000
    parse_config(data)


def test_the_largest_steps_is_accepted():
    parse_config(_with(UMODEL, "steps", MAX_STEPS))


# ------------------------------------------------------------------ did you mean
def test_a_typo_of_a_required_key_is_named(run_cli, tmp_path):
    data = copy.deepcopy(HEAT)
    data["stpes"] = data.pop("steps")
    line = _refused(data, "steps", run_cli, tmp_path)
    assert "missing required key ('stpes' is there: a misspelling of 'steps'?)" in line


def test_an_unknown_key_gets_a_did_you_mean(run_cli, tmp_path):
    data = _with(HEAT, "seeed", 3)
    assert "(did you mean 'seed'?)" in _refused(data, "seeed", run_cli, tmp_path)
    data = _with(UMODEL, "controller", {"learnig_rate": 0.3})
    assert "(did you mean 'learning_rate'?)" in _refused(data, "controller.learnig_rate",
                                                         run_cli, tmp_path)
    # nothing close: the list of keys instead
    data = _with(HEAT, "zzz", 3)
    assert "expected one of" in _refused(data, "zzz", run_cli, tmp_path)


# ------------------------------------------------------------ steady-state range
def test_a_heat_exchanger_level_outside_its_steady_state_range(run_cli, tmp_path):
    data = _with(HEAT, "reference", {"type": "steps", "levels": [[500, 500]], "hold": 50})
    line = _refused(data, "reference.levels[0]", run_cli, tmp_path)
    assert "steady-state range" in line
    data["reference"]["levels"] = [[10.0, 5.0], [20.0, 500.0]]
    _refused(data, "reference.levels[1]", run_cli, tmp_path)
    data["reference"] = {"type": "random-steps", "low": [0.0, 0.0], "high": [10.0, 500.0],
                         "hold": 50}
    _refused(data, "reference.high[1]", run_cli, tmp_path)
    # asked for on purpose, the impossible levels run
    data["reference"]["allow_unreachable"] = True
    parse_config(data)


@pytest.mark.parametrize("base", [HEAT, HAMMERSTEIN, UMODEL])
def test_steady_state_range_against_a_dense_grid(base):
    """The range computed from the polynomials' critical points holds every steady state
    of a 81 x 81 grid of inputs over the limits (an independent evaluation through
    ``plant.steady_state``), and the grid comes within 1e-3 of its ends."""
    plant = parse_config(copy.deepcopy(base)).plant
    lo, hi = steady_state_range(plant)
    u1 = np.linspace(plant.u_min[0], plant.u_max[0], 81)
    u2 = np.linspace(plant.u_min[1], plant.u_max[1], 81)
    ys = np.array([plant.steady_state(np.array([a, b])) for a in u1 for b in u2])
    span = hi - lo
    assert np.all(ys >= lo - 1e-9 * span) and np.all(ys <= hi + 1e-9 * span)
    np.testing.assert_allclose(ys.min(axis=0), lo, atol=1e-3 * np.max(span))
    np.testing.assert_allclose(ys.max(axis=0), hi, atol=1e-3 * np.max(span))


def test_levels_on_the_ends_of_the_steady_state_range_are_accepted():
    plant = parse_config(copy.deepcopy(HEAT)).plant
    lo, hi = steady_state_range(plant)
    parse_config(_with(HEAT, "reference", {"type": "steps", "levels": [list(lo), list(hi)],
                                           "hold": 50}))


# ------------------------------------------------------------- output files
def test_the_output_check_leaves_a_users_part_file_alone(run_cli, tmp_path):
    cfg = write_toml(tmp_path, _toml(UMODEL))
    part = tmp_path / "log.csv.part"
    part.write_text("mine")
    assert run_cli("simulate", cfg, "--log", tmp_path / "log.csv")[0] == 0
    assert part.read_text() == "mine"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["log.csv", "log.csv.part",
                                                          "run.toml"]


def test_log_and_plot_over_an_existing_file(run_cli, tmp_path):
    """The documented policy: written to a temporary file beside it, renamed over it when
    complete. A run refused before it starts leaves the old file as it was."""
    cfg = write_toml(tmp_path, _toml(UMODEL))
    log, fig = tmp_path / "log.csv", tmp_path / "fig.png"
    log.write_text("old log")
    fig.write_text("old figure")
    # refused at start (bad --plot ending): nothing changes
    _one_line_error(*run_cli("simulate", cfg, "--log", log, "--plot", tmp_path / "f.gif"),
                    "--plot")
    assert log.read_text() == "old log"
    status, _, err = run_cli("simulate", cfg, "--log", log, "--plot", fig)
    assert status == 0, err
    assert log.read_text().startswith("t,")
    assert fig.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["fig.png", "log.csv", "run.toml"]


def test_an_empty_log_name_is_refused(run_cli, tmp_path):
    cfg = write_toml(tmp_path, _toml(UMODEL))
    _one_line_error(*run_cli("simulate", cfg, "--log", ""), "--log")
    _one_line_error(*run_cli("simulate", cfg, "--plot", ""), "--plot")


# ------------------------------------------------------------- other commands
def test_reproduce_into_proc_is_one_line(run_cli):
    _one_line_error(*run_cli("reproduce", "--out", "/proc/x", "--quick"), "--out")


def test_plot_sweep_of_a_folder_says_so(run_cli, tmp_path):
    line = _one_line_error(*run_cli("plot-sweep", tmp_path), str(tmp_path))
    assert "is a folder" in line and "no such file" not in line
    missing = tmp_path / "none.parquet"
    assert "no such file" in _one_line_error(*run_cli("plot-sweep", missing), str(missing))


def test_analyze_refuses_a_pid_before_tuning_it(run_cli, tmp_path, monkeypatch):
    import importlib
    run_mod = importlib.import_module("umodel.config.run")

    def no_tuning(*args, **kwargs):
        raise AssertionError("the PID was tuned before the configuration was checked")

    monkeypatch.setattr(run_mod, "tuned_pid", no_tuning)
    cfg = write_toml(tmp_path, _toml(_with(HEAT, "controller", {"type": "pid"})))
    _one_line_error(*run_cli("analyze", cfg), "controller.type")


def test_read_toml_keeps_a_clean_file():
    """The bounded reader gives what tomllib gives for an ordinary file."""
    import tomllib
    from conftest import REPO
    path = REPO / "examples" / "heat_exchanger.toml"
    assert read_toml(path) == tomllib.loads(path.read_text())
