"""The supervisor (umodel/control/supervisor.py, S1-S3) in the compiled path: the
compiled step and closed loop against the Python reference, bit for bit, on runs where
it intervenes."""

from __future__ import annotations

import copy

import numpy as np
import pytest

from umodel import engine
from umodel.config import build, parse_config, run_config as run
from umodel.control.supervisor import Supervisor, SupervisorOptions, pool_size
from umodel.fast import FastIMC
from umodel.fast.layout import supports_controller

# x(u) = u + 0.5 u^2 - 0.3 u^3 on [-1, 1] spans about [-0.36, 1.2], static gain 1: the
# levels 1.5 and -0.8 are out of reach, the inverse sits on a limit with the error
# persisting, and the supervisor intervenes
LOCKED = {
    "steps": 600, "seed": 3,
    "plant": {"type": "hammerstein", "poly": [[0, 1.0, 0.5, -0.3]], "a": [[[0.6]]],
              "b": [[[0.4]]], "u_min": [-1], "u_max": [1], "noise_snr_db": 30},
    "reference": {"type": "steps", "levels": [[0.5], [1.5], [-0.8], [0.3]], "hold": 150,
                  "allow_unreachable": True}}
# 2x2 U-model plant, |F(U)| <= 1.6 on the first output, <= 1.45 on the second: +-3 are
# out of reach, both inputs sit on limits
LOCKED_2X2 = {
    "steps": 500, "seed": 2,
    "plant": {"type": "umodel", "c0": [0.1, -0.2], "a": [[[0.5, 0.1], [0.0, 0.3]]],
              "coefficients": [[[1.0, 0.2], [0.1, 0.8]], [[0.3, 0.0], [0.0, -0.2]],
                               [[0.05, 0.0], [0.0, 0.1]]],
              "u_min": [-1, -1], "u_max": [1, 1], "noise_snr_db": 30},
    "reference": {"type": "steps", "hold": 125, "allow_unreachable": True,
                  "levels": [[0.5, 0.2], [3.0, -3.0], [-3.0, 3.0], [0.2, 0.1]]}}

# the unreachable levels twice: more interventions
LOCKED_LONG = copy.deepcopy(LOCKED)
LOCKED_LONG["steps"] = 900
LOCKED_LONG["reference"]["levels"] = [[0.5], [1.5], [-0.8], [1.5], [-0.8], [0.3]]


def _cfg(base, **controller):
    """The supervisor's re-excitations (S1-S3) alone: these plants' targets are out of
    reach, so the hand-over (S4) would fire, and its horizon agrees between the engines
    to 1e-7 (tests/test_handover.py), not bit for bit."""
    d = copy.deepcopy(base)
    d["controller"] = {"supervisor": True, "supervisor_handover": 0, **controller}
    return parse_config(d)


def _same(a, b):
    a, b = np.asarray(a, float), np.asarray(b, float)
    assert a.shape == b.shape and np.array_equal(a, b, equal_nan=True)


def _compare(ref, fast):
    assert fast.steps == ref.steps and fast.diverged == ref.diverged
    for name in ("output", "measured", "inputs", "model_output", "target", "mu", "eta",
                 "yprime", "parameters", "regressors"):
        _same(getattr(ref, name), getattr(fast, name))
    assert set(ref.flags) == set(fast.flags)
    for k, v in ref.flags.items():
        assert np.array_equal(v, fast.flags[k]), k
    assert ref.tracking == fast.tracking
    assert ref.info == fast.info


def test_a_supervised_controller_is_compiled():
    cfg = _cfg(LOCKED)
    assert supports_controller(cfg.controller["imc"])
    said = []
    engine.run(cfg, "auto", False, notify=said.append)
    assert not any("Python reference" in s for s in said), said


@pytest.mark.parametrize("base,controller", [
    (LOCKED, {"estimator": "rls"}),         # P re-opened at each intervention
    (LOCKED, {"estimator": "eq38"}),        # y' = 1 while re-exciting (the rate rule)
    (LOCKED_2X2, {"estimator": "rls"}),
    # short interventions, often: more levels than the pool holds (it starts again)
    (LOCKED_LONG, {"estimator": "nlms", "supervisor_after": 2, "supervisor_steps": 4}),
])
def test_supervised_closed_loop_matches_reference(base, controller):
    cfg = _cfg(base, **controller)
    ref = run(cfg, record_parameters=True)
    fast = engine.run(cfg, "fast", record_parameters=True)
    n = ref.info["reexcitations"]
    assert n > 0 and ref.flags["reexciting"].sum() > 0   # the supervisor does act here
    _compare(ref, fast)
    if controller.get("supervisor_steps") == 4:
        # an intervention of 4 samples at a hold of 4 takes one level: more levels taken
        # than the pool of 32 * ceil(4 / 4) holds
        imc = cfg.controller["imc"]
        pool = pool_size(imc.supervisor, imc.excitation_hold)
        assert pool == 32 and n > pool
    # without the supervisor the run differs (else the comparison would prove little)
    plain = run(_cfg(base, **{**controller, "supervisor": False}))
    assert not np.array_equal(plain.inputs, ref.inputs)
    assert "reexciting" not in plain.flags and "reexcitations" not in plain.info


def test_fast_controller_steps_like_the_reference_with_a_rejected_sample():
    """FastIMC step by step against UModelIMC: inputs, every StepInfo field (the
    reexciting flag included) and the count, with non-finite readings in the run (one
    of them while re-exciting)."""
    cfg = _cfg(LOCKED, estimator="rls")
    b = build(cfg)
    ctrl = b.controller
    fimc = FastIMC.from_reference(build(cfg).controller)
    assert fimc.extra_flags == ctrl.extra_flags == ("reexciting",)
    plant, state = b.plant, b.plant.initial_state()
    seen_reexciting, rejected_while = 0, 0
    for t in range(cfg.steps):
        y = plant.output(state) + b.noise[t]
        if t % 37 == 0 or (ctrl._supervisor.active and rejected_while < 3):
            rejected_while += ctrl._supervisor.active
            y = np.full_like(y, np.nan)
        u_r, i_r = ctrl.step(y, b.reference[t + 1])
        u_f, i_f = fimc.step(y, b.reference[t + 1])
        _same(u_r, u_f)
        for k in i_r.__dataclass_fields__:
            _same(getattr(i_r, k), getattr(i_f, k))
        assert ctrl.exciting == fimc.exciting, t
        seen_reexciting += i_r.reexciting
        state = plant.step(state, u_r)
    assert seen_reexciting > 0 and rejected_while > 0
    assert ctrl.run_info() == fimc.run_info() and fimc.reexcitations > 0


def test_pool_is_the_stream_of_levels_drawn_one_by_one():
    """The supervisor's pool, drawn in one call, holds the levels one call per level
    would draw (so the reference's numbers are those of a draw per level), and starts
    again when used up."""
    opts = SupervisorOptions(True, steps=8)
    sup = Supervisor(opts, [-1.0, 0.0], [1.0, 2.0])
    lo, hi = np.array([-0.8, 0.2]), np.array([0.8, 1.8])
    k = pool_size(opts, 4)
    assert k == 32 * 2
    got = [sup.level(np.random.default_rng(5) if i == 0 else None, lo, hi, 4)
           for i in range(k + 3)]
    rng = np.random.default_rng(5)
    one_by_one = [rng.uniform(lo, hi) for _ in range(k)]
    np.testing.assert_array_equal(np.array(got[:k]), np.array(one_by_one))
    np.testing.assert_array_equal(np.array(got[k:]), np.array(one_by_one[:3]))
