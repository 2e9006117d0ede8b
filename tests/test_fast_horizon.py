"""The compiled receding horizon (umodel/fast/horizon.py) against the reference
HorizonSolver of umodel/control/horizon.py (H1-H4), which is its independent check."""

import copy
import json
import os
import pickle
import subprocess
import sys

import numpy as np
import pytest

from umodel.control import IMCConfig, UModelIMC
from umodel.control.horizon import HorizonOptions
from umodel.errors import DimensionError
from umodel.fast import FastIMC, simulate_batch, simulate_fast
from umodel.fast import record as R
from umodel.model import A0Spec, UModel
from umodel.plants import HammersteinPlant
from umodel.simulation import simulate


def nmp_siso():
    # y(t+1) = 0.6 y(t) + u(t) - 1.6 u(t-1): zero at z = 1.6, steady-state gain -1.5
    # against the one-step gain +1 (tests/test_horizon.py)
    return HammersteinPlant.from_arrays([[0.0, 1.0]], [[[0.6]]], [[[1.0]], [[-1.6]]],
                                        [-1.0], [1.0])


def coupled_mimo():
    # two coupled outputs with cubic and quadratic input terms; the first channel's
    # lag-1 input gain (-1.4) against its direct one (1.0) makes it non-minimum phase
    return HammersteinPlant.from_arrays([[0.0, 1.0, 0.0, 0.2], [0.0, 0.8, 0.1, 0.0]],
                                        [[[0.5, 0.1], [0.0, 0.4]]],
                                        [[[1.0, 0.2], [0.1, 0.8]],
                                         [[-1.4, 0.0], [0.0, 0.3]]],
                                        [-1.0, -1.0], [1.0, 1.0])


def steps_reference(p, n, hold, seed):
    levels = np.random.default_rng(seed).uniform(-0.5, 0.5, (n // hold + 1, p))
    return levels[np.arange(n) // hold]


CASES = {
    "siso, move weight": (nmp_siso, UModel(1, 1, 3, A0Spec("arx", 2, 1)),
                          HorizonOptions(15, 1e-3)),
    "siso, rate bound": (nmp_siso, UModel(1, 1, 3, A0Spec("arx", 2, 1)),
                         HorizonOptions(30, 0.01, u_rate_max=(0.05,))),
    "mimo, blocks": (coupled_mimo, UModel(2, 2, 3, A0Spec("arx", 2, 2)),
                     HorizonOptions(25, 1e-3, u_rate_max=(0.1, 0.2), moves=6)),
}


def pair(model, opts, plant, seed=3):
    cfg = IMCConfig(estimator="rls", learning_rate=0.999, a0=model.a0, horizon=opts)
    make = lambda: UModelIMC(model, cfg, plant.u_min, plant.u_max,  # noqa: E731
                             np.random.default_rng(seed))
    return make(), FastIMC.from_reference(make())


@pytest.mark.parametrize("case", list(CASES))
def test_compiled_horizon_runs_the_reference_s_loop(case):
    """Closed loops of the reference and of the compiled controller, each on its own
    plant, agree to rounding over 400 samples (start-up, then the horizon): the
    compiled plan sums the same terms in another order (the module doc)."""
    make_plant, model, opts = CASES[case]
    plant = make_plant()
    r = steps_reference(plant.p, 400, 80, 1)
    noise = 0.01 * np.random.default_rng(2).standard_normal((399, plant.p))
    py, fc = pair(model, opts, plant)
    a = simulate(plant, py, r, noise, warmup=50)
    b = simulate(plant, fc, r, noise, warmup=50)
    assert a.info["horizon"] == b.info["horizon"] == opts.horizon
    np.testing.assert_allclose(b.inputs, a.inputs, rtol=0, atol=1e-7)
    np.testing.assert_allclose(b.output, a.output, rtol=0, atol=1e-7)
    for k in ("exciting", "unreachable", "at_limit", "reexciting"):
        np.testing.assert_array_equal(b.flags[k], a.flags[k])
    if opts.u_rate_max is not None:   # the rate bound holds in closed loop
        du = np.abs(np.diff(b.inputs[fc.n_excitation:], axis=0))
        assert np.all(du <= np.asarray(opts.u_rate_max) + 1e-12)
    # the compiled loop, with the preview written by the kernel, is the same run
    _, fc2 = pair(model, opts, plant)
    c = simulate_fast(plant, fc2, r, noise, warmup=50)
    np.testing.assert_allclose(c.inputs, b.inputs, rtol=0, atol=1e-9)
    assert c.info == b.info


def test_preview_moves_the_input_before_a_step_and_a_wrong_width_is_refused():
    """With the reference previewed, the compiled horizon moves the input ahead of a
    reference step (the plant's inverse response needs it to, as in
    tests/test_horizon.py::test_rate_limit_and_preview); the reference moves at once."""
    plant = nmp_siso()
    model = UModel(1, 1, 3, A0Spec("arx", 2, 1))
    r = np.zeros((301, 1))
    r[250:] = 0.4
    py, fc = pair(model, HorizonOptions(15, 1e-3), plant)
    a = simulate(plant, py, r)
    b = simulate(plant, fc, r)
    np.testing.assert_allclose(b.inputs, a.inputs, rtol=0, atol=1e-7)
    before = b.inputs[236:249, 0] - b.inputs[235, 0]
    assert np.max(np.abs(before)) > 0.01
    with pytest.raises(DimensionError, match="rows of 1 references"):
        fc.set_preview(np.zeros((3, 2)))


def test_a_pickled_horizon_controller_goes_on_as_the_original():
    plant = nmp_siso()
    model = UModel(1, 1, 3, A0Spec("arx", 2, 1))
    _, fc = pair(model, HorizonOptions(12, 1e-3), plant)
    r = steps_reference(1, 200, 50, 4)
    simulate(plant, fc, r)
    # as in another process: the inverse's address in the pickled record is not valid
    # there, so unpickling must set it again (a record without it holds its input)
    state = copy.deepcopy(fc.__getstate__())
    state["_I"][R.I_HZ_SOLVE] = 0
    twin = pickle.loads(pickle.dumps(fc))
    twin.__setstate__(state)
    assert twin._I[R.I_HZ_SOLVE] != 0
    y = np.array([0.1])
    for k in range(5):
        fc.set_preview(np.tile(r[-1], (12, 1)))
        twin.set_preview(np.tile(r[-1], (12, 1)))
        u1, _ = fc.step(y, r[-1])
        u2, _ = twin.step(y, r[-1])
        np.testing.assert_array_equal(u1, u2)


def test_a_batch_of_horizon_loops_is_the_single_loops():
    plant = nmp_siso()
    model = UModel(1, 1, 3, A0Spec("arx", 2, 1))
    refs = [steps_reference(1, 300, 60, s) for s in (5, 6)]
    singles, ctrls = [], []
    for s, r in zip((7, 8), refs):
        ctrls.append(pair(model, HorizonOptions(10, 1e-3), plant, seed=s)[1])
        singles.append(simulate_fast(plant, pair(model, HorizonOptions(10, 1e-3), plant,
                                                 seed=s)[1], r))
    batch = simulate_batch([plant, plant], ctrls, refs)
    for one, many in zip(singles, batch):
        np.testing.assert_array_equal(one.inputs, many.inputs)


def test_reset_runs_the_same_horizon_loop_again():
    """reset() repacks the record: the plan's inverse address is set again (a record
    without it could not call the inverse)."""
    plant = nmp_siso()
    model = UModel(1, 1, 3, A0Spec("arx", 2, 1))
    _, fc = pair(model, HorizonOptions(12, 1e-3), plant)
    r = steps_reference(1, 200, 50, 9)
    first = simulate(plant, fc, r)
    fc.reset()
    again = simulate(plant, fc, r)
    np.testing.assert_array_equal(first.inputs, again.inputs)


def test_a_configured_horizon_runs_compiled_and_as_the_python_engine():
    """``[controller] horizon = N`` takes the compiled loop (``--engine fast`` no longer
    refuses it) and gives the Python engine's run to rounding; an RBF part in A_0 is
    refused by "fast" and runs on the Python engine under "auto"."""
    from umodel.config import parse_config
    from umodel.engine import run
    from umodel.errors import ConfigError
    base = {"steps": 160, "seed": 1,
            "plant": {"type": "hammerstein", "poly": [[0, 1]], "a": [[[0.6]]],
                      "b": [[[1.0]], [[-1.6]]], "u_min": [-1], "u_max": [1]},
            "reference": {"type": "reachable-steps", "hold": 40}}
    cfg = parse_config({**base, "controller": {"horizon": 12, "move_weight": 0.01}})
    fast, ref = run(cfg, engine="fast"), run(cfg, engine="python")
    assert fast.info["horizon"] == ref.info["horizon"] == 12
    np.testing.assert_allclose(fast.inputs, ref.inputs, rtol=0, atol=1e-7)
    rbf = parse_config({**base, "steps": 60, "controller": {"horizon": 12, "a0": "arx+rbf",
                                                            "rbf_neurons": 3}})
    with pytest.raises(ConfigError, match="--engine"):
        run(rbf, engine="fast")
    notes = []
    run(rbf, engine="auto", notify=notes.append)
    assert any("Python reference engine" in n for n in notes)


def test_a_sweep_with_a_horizon_prepares_its_kernel_before_the_workers(monkeypatch):
    import umodel.fast as fast
    from umodel.cli import sweep
    from umodel.sweep.grid import PlannedRun
    seen = []
    monkeypatch.setattr(fast, "prepare", lambda names, notify=None: seen.append(tuple(names)))
    sweep._prepare_kernels([PlannedRun(0, "a", {}, {"controller": {"horizon": 5}})])
    sweep._prepare_kernels([PlannedRun(0, "b", {}, {"controller": {"learning_rate": 0.9}})])
    assert seen == [("closed_loop", "horizon_s"), ("closed_loop",)]


def test_a_sweep_whose_runs_may_hand_over_says_the_horizon_compiles_in_a_worker(
        monkeypatch, capsys):
    """The default controller (RLS, supervisor on) may hand over to the horizon: with
    its kernel not yet cached, the sweep says where and how long it compiles; an NLMS or
    PID sweep, which never hands over, says nothing."""
    import importlib
    import umodel.fast as fast
    from umodel.cli import sweep
    prep = importlib.import_module("umodel.fast.prepare")    # (the package exports a
                                                              # function of that name)
    from umodel.sweep.grid import PlannedRun
    monkeypatch.setattr(fast, "prepare", lambda names, notify=None: None)
    monkeypatch.setattr(prep, "is_cached", lambda name: False)
    hx = {"steps": 50, "plant": {"type": "heat-exchanger"},
          "reference": {"type": "reachable-steps", "hold": 25}}

    def said(controller):
        data = dict(hx, **({"controller": controller} if controller is not None else {}))
        sweep._prepare_kernels([PlannedRun(0, "a", {}, data)] * 3)
        return capsys.readouterr().err
    err = said(None)
    assert err.count("\n") == 1 and "hands over to the receding horizon" in err
    assert f"about {prep.COMPILE_ESTIMATE_S['horizon_s']} s" in err
    assert said({"estimator": "nlms", "learning_rate": 0.5}) == ""
    assert said({"type": "pid"}) == ""
    assert said({"supervisor_handover": 0}) == ""
    assert said({"supervisor": False}) == ""
    monkeypatch.setattr(prep, "is_cached", lambda name: True)     # compiled already
    assert said(None) == ""


_PLAIN = """
import json, numpy as np
from umodel.config import parse_config
from umodel import engine
import umodel.fast.kernels as K
d = json.loads({cfg!r})
cfg = parse_config(d)
one = parse_config(dict(d, controller=dict(d["controller"], horizon=1)))
plain, ref = engine.run(cfg, "fast"), engine.run(cfg, "python")
step = engine.run(one, "python")
print(json.dumps({{"jit": hasattr(K.imc_step, "signatures"), "horizon": plain.info["horizon"],
                  "du": float(np.max(np.abs(plain.inputs - ref.inputs))),
                  "vs_one_step": float(np.max(np.abs(plain.inputs - step.inputs)))}}))
"""


def test_the_horizon_kernel_runs_as_plain_python():
    """Under NUMBA_DISABLE_JIT=1 the step reaches the horizon's kernel too (its
    "address" a number mapped back to the function), and plans as the reference does."""
    d = {"steps": 120, "seed": 1,
         "plant": {"type": "hammerstein", "poly": [[0, 1]], "a": [[[0.6]]],
                   "b": [[[1.0]], [[-1.6]]], "u_min": [-1], "u_max": [1]},
         "reference": {"type": "reachable-steps", "hold": 40},
         "controller": {"horizon": 8, "move_weight": 0.01}}
    env = dict(os.environ, NUMBA_DISABLE_JIT="1")
    out = subprocess.run([sys.executable, "-c", _PLAIN.format(cfg=json.dumps(d))],
                         env=env, capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr
    got = json.loads(out.stdout.strip().splitlines()[-1])
    assert got["jit"] is False and got["horizon"] == 8
    assert got["du"] < 1e-7 and got["vs_one_step"] > 1e-3


def test_re_excitations_under_the_horizon_as_the_reference():
    """A set point out of reach pins the planned input on a limit with the error
    persisting: the supervisor re-excites (S3) while the horizon is on, and the plan
    starts again from the input held afterwards (UModelIMC._reopen); the compiled loop
    does the same, to rounding."""
    plant = nmp_siso()
    model = UModel(1, 1, 3, A0Spec("arx", 2, 1))
    r = np.full((400, 1), 0.3)
    r[150:300] = 3.0              # |steady-state gain| 1.5 with |u| <= 1: out of reach
    py, fc = pair(model, HorizonOptions(12, 1e-3), plant)
    a, b = simulate(plant, py, r), simulate(plant, fc, r)
    assert a.info["reexcitations"] == b.info["reexcitations"] >= 1
    assert np.any(b.flags["reexciting"][fc.n_excitation:])
    np.testing.assert_allclose(b.inputs, a.inputs, rtol=0, atol=1e-7)
