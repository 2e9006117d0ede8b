"""umodel.engine: the compiled engine under the commands, its fallback, and the compiled
PID loop and tuner against the reference (``tests/test_fast.py`` explains the
tolerances: the kernels do the reference's operations in its order, and differ only
where numpy's BLAS or SIMD routines round differently)."""

from __future__ import annotations

import copy

import numpy as np
import pytest

from umodel import engine
from umodel.config import build, parse_config, run_config as run
from umodel.control.pid import PIDController, PIDGains
from umodel.tuning.pid import tune_pid
from umodel.errors import ConfigError
from umodel.fast import pid as fast_pid
from umodel.tuning import cache as pid_cache
from umodel.simulation import simulate

HX = {"steps": 400, "seed": 1, "plant": {"type": "heat-exchanger", "noise_snr_db": 20},
      "reference": {"type": "reachable-steps", "hold": 200}}
HAMMERSTEIN = {
    "steps": 300, "seed": 3,
    "plant": {"type": "hammerstein", "poly": [[0, 1.0, 0.5, -0.3]], "a": [[[0.6]]],
              "b": [[[0.4]]], "u_min": [-1], "u_max": [1], "noise_snr_db": 30},
    "reference": {"type": "reachable-steps", "hold": 100}}


def _cfg(base, **controller):
    d = copy.deepcopy(base)
    if controller:
        d["controller"] = controller
    return parse_config(d)


def _close(a, b, rtol):
    a, b = np.asarray(a, float), np.asarray(b, float)
    assert a.shape == b.shape
    assert np.array_equal(np.isnan(a), np.isnan(b))
    ok = ~np.isnan(a)
    np.testing.assert_allclose(b[ok], a[ok], rtol=rtol,
                               atol=rtol * (1 + np.max(np.abs(a[ok]), initial=0.0)))


def test_fast_run_records_what_the_reference_records():
    """The same SimulationResult fields, parameters and regressors included; the
    heat exchanger's excitation phase agrees to 1e-12 (tests/test_fast.py)."""
    cfg = _cfg(HX)
    ref, fast = run(cfg), engine.run(cfg, "fast")
    assert fast.parameters.shape == ref.parameters.shape
    assert fast.regressors.shape == ref.regressors.shape
    assert set(fast.flags) == set(ref.flags)
    n = int(np.sum(ref.flags["exciting"]))
    _close(ref.output[:n], fast.output[:n], 1e-12)
    _close(ref.parameters[:n], fast.parameters[:n], 1e-9)
    assert fast.summary().keys() == ref.summary().keys()


def test_python_engine_is_the_reference():
    cfg = _cfg(HAMMERSTEIN)
    a, b = engine.run(cfg, "python"), run(cfg)
    assert np.array_equal(a.output, b.output) and a.tracking == b.tracking


def test_auto_falls_back_with_one_line_and_fast_refuses():
    cfg = _cfg(HAMMERSTEIN, inverse="roots")
    said = []
    res = engine.run(cfg, "auto", notify=said.append)
    assert res.tracking == run(cfg).tracking
    assert len(said) == 1 and "Python reference" in said[0]
    with pytest.raises(ConfigError, match="--engine"):
        engine.run(cfg, "fast")
    with pytest.raises(ConfigError, match="--engine"):
        engine.run(cfg, "turbo")


def test_compiled_controller_against_a_python_plant():
    """A plant without a compiled form (the robot arm) runs the compiled controller in
    the Python loop: the reference's numbers within the step test's tolerance, over
    the excitation and the first closed-loop samples."""
    d = {"steps": 120, "seed": 1, "plant": {"type": "robot-arm", "load": "strings"},
         "reference": {"type": "workspace-steps", "hold_s": 4.0}}
    cfg = parse_config(d)
    b = build(cfg)
    plan = engine._plan_objects(b.plant, b.controller, "auto")
    assert plan.kind == "compiled-controller"
    ref = run(cfg)
    fast = engine.run(cfg, "fast")
    assert fast.parameters is not None and fast.regressors is not None
    _close(ref.inputs, fast.inputs, 1e-7)
    _close(ref.output, fast.output, 1e-7)
    for k, v in ref.flags.items():
        assert np.array_equal(v, fast.flags[k]), k


@pytest.mark.parametrize("base,gains", [
    (HX, dict(kp=[0.3, 0.2], ki=[0.05, 0.04], kd=[0.1, 0.0])),
    (HAMMERSTEIN, dict(kp=0.8, ki=0.3, kd=0.05)),
])
def test_compiled_pid_loop_matches_the_reference(base, gains):
    """PIDController.step line by line, with noise, decoupler and anti-windup (the heat
    exchanger's inputs reach their limits)."""
    cfg = _cfg(base, type="pid", **gains)
    b = build(cfg)
    ref = simulate(b.plant, b.controller, b.reference, b.noise, cfg.steps, b.warmup)
    b2 = build(cfg)
    fast = engine.simulate(b2.plant, b2.controller, b2.reference, b2.noise, cfg.steps,
                           b2.warmup, engine="fast")
    assert np.any(ref.inputs == b.plant.u_max) or np.any(ref.inputs == b.plant.u_min) \
        or base is HAMMERSTEIN
    _close(ref.inputs, fast.inputs, 1e-12)
    _close(ref.output, fast.output, 1e-12)
    assert fast.parameters is None and ref.parameters is None
    assert {k: v.tolist() for k, v in fast.flags.items()} == \
        {k: v.tolist() for k, v in ref.flags.items()}
    assert fast.diverged == ref.diverged


def test_compiled_pid_tuning_gives_the_reference_gains(tmp_path, monkeypatch):
    """tune_pid_fast is tune_pid with the compiled loop as simulator: on a short tuning
    reference, the same gains; then cached (no second tuning, in memory or on disk)."""
    monkeypatch.setenv("UMODEL_CACHE_DIR", str(tmp_path))
    monkeypatch.setattr(pid_cache, "MEMORY", {})
    plant = parse_config(HX).plant
    from umodel.config.run import pid_tuning_reference
    reference = pid_tuning_reference(plant, 50)
    want = tune_pid(plant, reference, warmup=20, max_evals=25)
    got = fast_pid.tune_pid_fast(plant, reference, warmup=20, max_evals=25)
    for k in ("kp", "ki", "kd"):
        np.testing.assert_allclose(getattr(got, k), getattr(want, k), rtol=1e-9)
    np.testing.assert_array_equal(got.decoupler, want.decoupler)
    assert list((tmp_path / "pid").glob("*.json"))

    def no_tuning(*a, **k):
        raise AssertionError("tuned twice")
    monkeypatch.setattr(fast_pid, "tune_pid", no_tuning)
    again = fast_pid.tune_pid_fast(plant, reference, warmup=20, max_evals=25)
    assert np.array_equal(again.kp, got.kp)
    monkeypatch.setattr(pid_cache, "MEMORY", {})           # a new process: from disk
    from_disk = fast_pid.tune_pid_fast(plant, reference, warmup=20, max_evals=25)
    assert np.array_equal(from_disk.ki, got.ki)
    assert np.array_equal(from_disk.decoupler, got.decoupler)


def test_a_tuned_pid_config_is_tuned_on_the_engine(monkeypatch):
    """``[controller] type = "pid"`` without gains: the engine's tuner is used, and the
    resulting controller is the one make_pid builds from those gains."""
    seen = []

    def fake(plant, reference, warmup=0, decouple=True, **kwargs):
        seen.append(len(reference))
        return PIDGains(np.full(plant.p, 0.1), np.full(plant.p, 0.01), np.zeros(plant.p))
    monkeypatch.setattr(fast_pid, "tune_pid_fast", lambda *a, notify=None, **k: fake(*a, **k))
    import umodel.fast as F
    monkeypatch.setattr(F, "tune_pid_fast", lambda *a, notify=None, **k: fake(*a, **k))
    cfg = _cfg(HX, type="pid")
    b = engine.build(cfg, "auto")
    assert seen and isinstance(b.controller, PIDController)
    assert b.controller.gains.kp[0] == 0.1


HAMMERSTEIN_TOML = """
steps = 300
seed = 3
[plant]
type = "hammerstein"
poly = [[0, 1.0, 0.5, -0.3]]
a = [[[0.6]]]
b = [[[0.4]]]
u_min = [-1]
u_max = [1]
noise_snr_db = 30
[reference]
type = "reachable-steps"
hold = 100
"""


def test_the_cli_takes_the_engine_option(run_cli, tmp_path):
    path = tmp_path / "run.toml"
    path.write_text(HAMMERSTEIN_TOML)
    outs = {}
    for name in ("python", "fast", "auto"):
        status, out, err = run_cli("simulate", path, "--json", "--engine", name)
        assert status == 0, err
        outs[name] = out
    import json
    a, b = json.loads(outs["python"]), json.loads(outs["fast"])
    np.testing.assert_allclose(a["rmse"], b["rmse"], rtol=1e-9)
    status, _, err = run_cli("simulate", path, "--engine", "turbo")
    assert status == 2 and "--engine" in err


@pytest.mark.parametrize("lr,steps,seed,trips", [(1.0, 1500, 0, False),
                                                 (1.0, 1000, 0, True),
                                                 (0.5, 1000, 0, False),
                                                 (1.5, 300, 6, True)])
def test_engines_agree_on_divergence_bit_for_bit(lr, steps, seed, trips):
    """NLMS on the noisy heat exchanger at the edge of its bound (``mu/eta = 1.0``; Eq. 36
    with ``y' = 1`` allows up to 2), where the loop amplifies a last-bit difference at
    every sample, inside it (0.5) and far past it (1.5). The reference sums its products
    in the kernels' order (``umodel.numeric``), so both engines compute the same bits:
    outputs, inputs and parameters identical, and the same trip sample. ``trips`` says
    which outcome each case exercises (``benchmarks/engines_agree.py``: 10 runs of 20,000
    samples). The supervisor is off here (its re-excitation would spare the last run;
    supervised runs are compared in ``tests/test_fast_supervisor.py``)."""
    d = {"steps": steps, "seed": seed,
         "plant": {"type": "heat-exchanger", "noise_snr_db": 20},
         "reference": {"type": "reachable-steps", "hold": 300},
         "controller": {"type": "umodel-imc", "estimator": "nlms", "learning_rate": lr,
                        "supervisor": False}}
    cfg = parse_config(d)
    ref, fast = run(cfg, record_parameters=True), engine.run(cfg, "fast", True)
    assert ref.diverged == trips
    assert fast.diverged == ref.diverged and fast.diverged_at == ref.diverged_at
    for name in ("output", "inputs", "parameters", "model_output"):
        np.testing.assert_array_equal(getattr(fast, name), getattr(ref, name), err_msg=name)
