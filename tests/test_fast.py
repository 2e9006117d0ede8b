"""The compiled fast path (umodel.fast) against the readable reference path.

Tolerances: none, in most tests. The kernels take the reference's operations in the
reference's order, and the reference sums its products and solves its small systems in
the kernels' order (``umodel.numeric``) rather than through BLAS and LAPACK, so whole
runs are compared bit for bit. Where LAPACK still enters (the ``pinv`` remedy's SVD),
``RTOL = 1e-9`` leaves room for the RLS gain (``P(0) = 1e3 I``) to amplify a last-bit
difference; the heat exchanger's loop is sensitive in itself (perturbing the reference
path's noise by 1e-14 relative moves its outputs by ~0.1 after a few hundred samples, see
the ``perturbed`` reference run below), which is why its runs must be identical rather
than close.
"""

from __future__ import annotations

import copy
import json
import os
import subprocess
import sys

import numpy as np
import pytest

from umodel.config import build, parse_config, run_config as run
from umodel.control.imc import IMCConfig
from umodel.errors import DimensionError
from umodel import engine
from umodel.fast import FastIMC, simulate_fast
from umodel.fast import constants as C
from umodel.fast import kernels as K
from umodel.fast.layout import pack_controller
from umodel.fast.record import I_HAS_LINV
from umodel.inversion import NewtonOptions, NewtonSolver
from umodel.model import A0Spec, UModel
from umodel.simulation import simulate

RTOL = 1e-9

UMODEL_PLANT = {
    "steps": 400, "seed": 2,
    "plant": {"type": "umodel", "c0": [0.1, -0.2], "a": [[[0.5, 0.1], [0.0, 0.3]]],
              "coefficients": [[[1.0, 0.2], [0.1, 0.8]], [[0.3, 0.0], [0.0, -0.2]],
                               [[0.05, 0.0], [0.0, 0.1]]],
              "u_min": [-1, -1], "u_max": [1, 1], "noise_snr_db": 30},
    "reference": {"type": "reachable-steps", "hold": 100}}
HAMMERSTEIN = {
    "steps": 400, "seed": 3,
    "plant": {"type": "hammerstein", "poly": [[0, 1.0, 0.5, -0.3]], "a": [[[0.6]]],
              "b": [[[0.4]]], "u_min": [-1], "u_max": [1], "noise_snr_db": 30},
    "reference": {"type": "reachable-steps", "hold": 100}}
HEAT_EXCHANGER = {"steps": 800, "seed": 1, "plant": {"type": "heat-exchanger"},
                  "reference": {"type": "reachable-steps", "hold": 200}}


def _cfg(base, **controller):
    d = copy.deepcopy(base)
    if controller:
        d["controller"] = controller
    return parse_config(d)


def _close(a, b, rtol=0.0):
    a, b = np.asarray(a, float), np.asarray(b, float)
    assert a.shape == b.shape
    assert np.array_equal(np.isnan(a), np.isnan(b))
    ok = ~np.isnan(a)
    np.testing.assert_allclose(b[ok], a[ok], rtol=rtol, atol=rtol * (1 + np.max(np.abs(
        a[ok]), initial=0.0)))


def _compare_results(ref, fast, rtol=0.0):
    assert fast.steps == ref.steps
    assert fast.diverged == ref.diverged and fast.diverged_at == ref.diverged_at
    for name in ("output", "measured", "inputs", "model_output", "target", "mu", "eta",
                 "yprime", "reference"):
        _close(getattr(ref, name), getattr(fast, name), rtol)
    for k, v in ref.flags.items():
        assert np.array_equal(v, fast.flags[k]), k
    for k in ("rmse", "iae", "ise", "max_abs_error"):
        _close(ref.metrics[k], fast.metrics[k], rtol)
    assert ref.metrics["u_saturated_fraction"] == fast.metrics["u_saturated_fraction"]


# ------------------------------------------------------------- Newton alone
@pytest.mark.parametrize("remedy", ["regularize", "pinv", "previous"])
def test_newton_matches_reference_solver(remedy):
    """Kernel Newton vs NewtonSolver.solve on random reachable and unreachable targets."""
    rng = np.random.default_rng(7)
    model = UModel(2, 2, 3, A0Spec(kind="constant"))
    cfg = IMCConfig(degree=3, a0=model.a0, estimator="nlms",
                    newton=NewtonOptions(remedy=remedy))
    lo, hi = np.array([-1.0, -1.0]), np.array([1.0, 1.0])
    S, I = pack_controller(model, cfg, lo, hi, np.random.default_rng(0))
    n_conv = 0
    for _ in range(200):
        theta = rng.normal(size=(2, model.n_features))
        c, A = model.split(theta, np.ones(1))
        u_true = rng.uniform(-1.2, 1.2, 2)          # some of them outside the limits
        target = UModel.evaluate(c, A, u_true)
        u0 = rng.uniform(-1, 1, 2)
        solver = NewtonSolver(lo, hi, cfg.newton)
        res = solver.solve(c, A, target, u0)
        u = np.zeros(2)
        r_fast, conv, sing = K.newton_solve(S, I, c, theta, target, u0, u)
        I[I_HAS_LINV] = 0                            # a fresh solver for every problem
        assert conv == res.converged
        assert sing == res.singular
        n_conv += conv
        if res.converged:
            np.testing.assert_allclose(u, res.u, rtol=1e-9, atol=1e-9)
        else:   # a stall point: only its residual is well defined
            np.testing.assert_allclose(r_fast, res.residual, rtol=1e-6, atol=1e-12)
    assert 20 < n_conv < 200   # both kinds of problem were met


def test_kernel_copies_of_the_inverse_constants_equal_the_reference():
    """umodel.fast.constants copies the reference's constants (numba freezes a global
    into the compiled code): the copies must stay equal to the originals."""
    from umodel.estimation import rates
    from umodel.inversion import newton as N
    assert (C.BOOST_MIN, C.BOOST_FLOOR, C.STALL) == (N.BOOST_MIN, N.BOOST_FLOOR, N.STALL)
    assert (C.GRID_MAX_INPUTS, C.GRID_CANDIDATES, C.PROBE_ITER) == (
        N.GRID_MAX_INPUTS, N.GRID_CANDIDATES, N.PROBE_ITER)
    assert C.YPRIME_FLOOR == rates._YPRIME_FLOOR
    for m in range(1, N.GRID_MAX_INPUTS + 1):
        assert C.grid_size(m) == N.grid_size(m)


def _kernel_grid(model, lo, hi, c, A, target, u_away):
    """The compiled grid search on the limits and scratch of a packed controller."""
    cfg = IMCConfig(degree=model.degree, a0=model.a0, estimator="nlms")
    S, I = pack_controller(model, cfg, lo, hi, np.random.default_rng(0))
    out = np.full((3, model.m), np.nan)
    n = K.grid_search(S, I, c, np.ascontiguousarray(A), target, np.asarray(u_away, float),
                      3, out)
    return list(out[:n])


@pytest.mark.parametrize("m", [1, 2, 3, 4])
def test_grid_search_kernel_picks_the_reference_candidates(m):
    """Same candidates, same order, on random problems with integer coefficients (ties),
    a warm result on a limit, and a model that overflows to NaN on part of the grid."""
    from umodel.inversion.newton import grid_search
    rng = np.random.default_rng(m)
    model = UModel(m, m, 3, A0Spec(kind="constant"))
    lo, hi = -np.ones(m), 2.0 * np.ones(m)
    cases = []
    for _ in range(20):
        A = rng.integers(-3, 4, size=(3, m, m)).astype(float)
        cases.append((rng.integers(-3, 4, size=m).astype(float), A,
                      rng.integers(-20, 20, size=m).astype(float),
                      np.where(rng.random(m) < 0.5, lo, rng.uniform(lo, hi))))
    A = np.zeros((3, m, m))
    A[0] = 1e308 * np.eye(m)
    A[1] = -1e308 * np.eye(m)
    cases.append((np.zeros(m), A, np.ones(m), np.full(m, np.nan)))
    for c, A, target, u_away in cases:
        with np.errstate(over="ignore", invalid="ignore"):     # the overflowing model
            ref = [u for u, _ in grid_search(c, A, target, lo, hi, u_away=u_away, count=3)]
        fast = _kernel_grid(model, lo, hi, c, A, target, u_away)
        assert len(ref) == len(fast)
        for a, b in zip(ref, fast):
            np.testing.assert_array_equal(a, b)


@pytest.mark.parametrize("remedy", ["regularize", "pinv", "previous"])
def test_newton_vanishing_jacobian_is_singular(remedy):
    """F(u) = u - u^2 / 2 has F'(1) = 0 by cancellation of terms of size 1: from u0 near 1
    the 1x1 Jacobian (condition number 1) counts as singular in both solvers."""
    model = UModel(1, 1, 2, A0Spec(kind="constant"))
    cfg = IMCConfig(degree=2, a0=model.a0, estimator="nlms",
                    newton=NewtonOptions(remedy=remedy))
    lo, hi = np.array([-2.0]), np.array([2.0])
    S, I = pack_controller(model, cfg, lo, hi, np.random.default_rng(0))
    theta = np.array([[0.0, 1.0, -0.5]])
    c, A = model.split(theta, np.ones(1))
    seen = 0
    for u0, target in [(1.0 + 1e-14, 0.3), (1.0 - 3e-15, 0.45), (1.0, 0.2), (0.2, 0.1),
                       (1.0 + 1e-13, 0.7)]:
        u0 = np.array([u0])
        res = NewtonSolver(lo, hi, cfg.newton).solve(c, A, np.array([target]), u0)
        u = np.zeros(1)
        I[I_HAS_LINV] = 0
        r_fast, conv, sing = K.newton_solve(S, I, c, theta, np.array([target]), u0, u)
        assert (conv, sing) == (res.converged, res.singular)
        seen += sing
        np.testing.assert_allclose(u, res.u, rtol=1e-9, atol=1e-9)
        np.testing.assert_allclose(r_fast, res.residual, rtol=1e-6, atol=1e-12)
    assert 0 < seen < 5


@pytest.mark.parametrize("remedy", ["regularize", "pinv", "previous"])
def test_newton_3x3_matches_reference_solver(remedy):
    """The general (Jacobi SVD) path of the singular test, 3 inputs and outputs."""
    rng = np.random.default_rng(11)
    model = UModel(3, 3, 2, A0Spec(kind="constant"))
    cfg = IMCConfig(degree=2, a0=model.a0, estimator="nlms",
                    newton=NewtonOptions(remedy=remedy))
    lo, hi = -np.ones(3), np.ones(3)
    S, I = pack_controller(model, cfg, lo, hi, np.random.default_rng(0))
    n_conv = 0
    for _ in range(100):
        theta = rng.normal(size=(3, model.n_features))
        c, A = model.split(theta, np.ones(1))
        target = UModel.evaluate(c, A, rng.uniform(-1.2, 1.2, 3))
        u0 = rng.uniform(-1, 1, 3)
        res = NewtonSolver(lo, hi, cfg.newton).solve(c, A, target, u0)
        u = np.zeros(3)
        I[I_HAS_LINV] = 0
        r_fast, conv, sing = K.newton_solve(S, I, c, theta, target, u0, u)
        assert (conv, sing) == (res.converged, res.singular)
        n_conv += conv
        if res.converged:
            np.testing.assert_allclose(u, res.u, rtol=1e-9, atol=1e-9)
        else:
            np.testing.assert_allclose(r_fast, res.residual, rtol=1e-6, atol=1e-12)
    assert 10 < n_conv < 100


# ------------------------------------------------------- controller, stepwise
@pytest.mark.parametrize("estimator", ["lms", "nlms", "eq38", "eq36", "rls"])
@pytest.mark.parametrize("a0", ["arx", "arx+rbf"])
def test_controller_step_matches_reference(estimator, a0):
    """FastIMC.step and UModelIMC.step on the same measurements, sample by sample."""
    # eq38 at its default 0.95 x 2 eta |y'| diverges on this plant (|y'| > 1: above the
    # NLMS bound), and a diverging run amplifies last-bit differences past RTOL; 0.3 stays
    # bounded and still runs the y' = 1 rule of the excitation and the model's y' after it
    rate = {"learning_rate": 0.3} if estimator == "eq38" else {}
    cfg = _cfg(UMODEL_PLANT, estimator=estimator, a0=a0, regressor_outputs="filtered", **rate)
    b = build(cfg)
    ref = b.controller
    fast = FastIMC.from_reference(build(cfg).controller)
    plant, state = b.plant, b.plant.initial_state()
    for t in range(cfg.steps):
        y = plant.output(state) + b.noise[t]
        if t in (10, 150, 151):
            y = y * np.nan       # lost samples (in excitation, and two in a row): both hold
            # the input and advance the model on its own prediction
        u_r, i_r = ref.step(y, b.reference[t + 1])
        u_f, i_f = fast.step(y, b.reference[t + 1])
        _close(u_r, u_f)
        _close(ref.theta, fast.theta)
        for name in ("y_model", "error", "mu", "yprime", "target"):
            _close(getattr(i_r, name), getattr(i_f, name))
        for name in ("updated", "exciting", "singular", "unreachable", "at_limit",
                     "rejected"):
            assert getattr(i_r, name) == getattr(i_f, name), (t, name)
        state = plant.step(state, u_r)
    assert fast.t == ref.t and fast.diverged == ref.diverged


def test_info_false_returns_none_and_same_input():
    cfg = _cfg(UMODEL_PLANT)
    b = build(cfg)
    a = FastIMC.from_reference(b.controller, info=True)
    c = FastIMC.from_reference(build(cfg).controller, info=False)
    y = b.plant.output(b.plant.initial_state())
    ua, ia = a.step(y, b.reference[1])
    uc, ic = c.step(y, b.reference[1])
    assert ic is None and ia is not None
    assert np.array_equal(ua, uc)
    assert c.last.exciting


@pytest.mark.parametrize("info", [True, False])
def test_step_rejects_wrong_lengths_and_leaves_the_state(info):
    """The compiled entry point reads p entries of y and r_next: a vector of another
    length is a DimensionError naming both shapes, and the controller is untouched."""
    b = build(_cfg(UMODEL_PLANT))
    c = FastIMC.from_reference(b.controller, info=info)
    y = b.plant.output(b.plant.initial_state())
    c.step(y, b.reference[1])
    S, I = c._S.copy(), c._I.copy()
    # (2-D and deeper arrays too: the entry point would unbox them as 1-D, past its
    # own storage, and read the first p entries of the flattened array)
    for bad_y, bad_r in [(y[:1], b.reference[2]), (y, np.ones(3)), (np.ones((1, 2)), y),
                         (np.ones((2, 1)), y), (np.ones((2, 2)), y), (y, np.ones((2, 2))),
                         (np.ones((2,) + (1,) * 7), y)]:
        with pytest.raises(DimensionError, match=r"2 outputs and 2 references"):
            c.step(bad_y, bad_r)
        assert np.array_equal(c._S, S, equal_nan=True) and np.array_equal(c._I, I)


def test_step_takes_lists_ints_and_strided_views_as_float_vectors():
    """Inputs are made C-contiguous float64 before the (type-blind) entry point: a list,
    an int array and a strided view give the same step as the float vector (the whole
    state compared: the first input is the excitation staircase, whatever y is, but the
    output history and range record y)."""
    def first_step(y, r):
        c = FastIMC.from_reference(build(_cfg(UMODEL_PLANT)).controller)
        u, _ = c.step(y, r)
        return u, c._S.copy()

    y, r = np.array([1.0, 2.0]), build(_cfg(UMODEL_PLANT)).reference[1]
    u0, S0 = first_step(y, r)
    assert not np.array_equal(first_step(np.array([1.0, 2.5]), r)[1], S0, equal_nan=True)
    wide = np.zeros((2, 4))
    wide[:, 1] = y
    for yy, rr in [([1.0, 2.0], list(r)), (np.array([1, 2]), r), (wide[:, 1], r)]:
        u, S = first_step(yy, rr)
        assert np.array_equal(u, u0) and np.array_equal(S, S0, equal_nan=True)


def test_pickled_controller_steps_on_its_own_state():
    """A FastIMC through pickle carries on exactly where the original would, and its
    views (theta, the returned U) are of its own state, not copies frozen at pickling."""
    import pickle
    b = build(_cfg(UMODEL_PLANT))
    a = FastIMC.from_reference(b.controller)
    plant, state = b.plant, b.plant.initial_state()
    for t in range(60):
        u, _ = a.step(plant.output(state), b.reference[t + 1])
        state = plant.step(state, u)
    c = pickle.loads(pickle.dumps(a))
    assert np.shares_memory(c.theta, c._S) and not np.shares_memory(c.theta, a._S)
    for t in range(60, 120):
        y = plant.output(state)
        ua, _ = a.step(y, b.reference[t + 1])
        uc, _ = c.step(y, b.reference[t + 1])
        assert np.array_equal(ua, uc), t
        np.testing.assert_array_equal(c.theta, a.theta)
        state = plant.step(state, ua)


# ------------------------------------------------------- whole closed loops
@pytest.mark.parametrize("base,controller", [
    (UMODEL_PLANT, {"estimator": "nlms"}),
    (UMODEL_PLANT, {"estimator": "rls", "singular_remedy": "pinv"}),
    (HAMMERSTEIN, {"estimator": "rls"}),
    (HAMMERSTEIN, {"estimator": "lms", "singular_remedy": "previous"}),
    (HAMMERSTEIN, {"estimator": "eq36"}),
    # LMS at mu = 3 diverges within the excitation: both take the controller out of the
    # loop at the same sample and hold its input to the end
    (UMODEL_PLANT, {"estimator": "lms", "learning_rate": 3.0}),
])
def test_closed_loop_matches_reference(base, controller):
    cfg = _cfg(base, **controller)
    ref = run(cfg, record_parameters=True)
    fast = engine.run(cfg, "fast", record_parameters=True)
    # bit for bit, except where the pinv remedy's LAPACK SVD enters
    rtol = RTOL if controller.get("singular_remedy") == "pinv" else 0.0
    _compare_results(ref, fast, rtol)
    _close(ref.parameters, fast.parameters, rtol)
    _close(ref.regressors, fast.regressors, rtol)
    if controller.get("learning_rate") == 3.0:      # the case must diverge to test that
        assert ref.diverged and ref.steps == cfg.steps


UNREACHABLE = copy.deepcopy(HAMMERSTEIN)
# x(u) = u + 0.5 u^2 - 0.3 u^3 on [-1, 1] spans about [-0.36, 1.2] and the static gain
# b / (1 - a) is 1: the levels 1.5 and -0.8 are out of reach
UNREACHABLE["reference"] = {"type": "steps", "levels": [[0.5], [1.5], [-0.8], [0.3]],
                            "hold": 100, "allow_unreachable": True}
# 2x2: |F(U)| <= 0.1 + 1.35 + 0.15 on the first output, so 3 is out of reach; the second
# input gets its own probing period
UNREACHABLE_2X2 = copy.deepcopy(UMODEL_PLANT)
UNREACHABLE_2X2["reference"] = {"type": "steps", "hold": 100, "allow_unreachable": True,
                                "levels": [[0.5, 0.2], [3.0, -0.5], [-0.4, 3.0], [0.2, 0.1]]}
# past the second level the probed loop is sensitive in itself: scaling y by 1 +- 1e-15
# in the reference alone moves its inputs by up to 0.06 from sample 224 on
UNREACHABLE_2X2["steps"] = 210


@pytest.mark.parametrize("base,controller", [
    (UNREACHABLE, {"newton_restart_cooldown": 3}),
    (UNREACHABLE, {"probe_after": 5, "probe_amplitude": 0.05}),
    (UNREACHABLE, {"newton_restart_cooldown": 2, "probe_after": 7, "estimator": "nlms"}),
    (UNREACHABLE_2X2, {"newton_restart_cooldown": 4, "probe_after": 6}),
])
def test_cooldown_and_probing_match_reference(base, controller):
    """restart_cooldown (NewtonOptions) and probe_after (IMCConfig) on unreachable targets:
    the compiled loop, and FastIMC step by step, against the reference. Probing moves an
    input that rests on a limit, so the supervisor's hand-over test (S4) would see a loop
    on its limits with the error persisting: it is off here (tests/test_handover.py)."""
    cfg = _cfg(base, **controller, supervisor_handover=0)
    ref = run(cfg, record_parameters=True)
    fast = engine.run(cfg, "fast", record_parameters=True)
    _compare_results(ref, fast)
    _close(ref.parameters, fast.parameters)
    assert ref.flags["unreachable"].sum() > 50
    # the options do act on this run (else the test would prove nothing): probing moves
    # the inputs; the cooldown skips searches (which, when the grid search finds nothing
    # better than the warm start, leaves the inputs as they were)
    if "probe_after" in controller:
        plain = run(_cfg(base, **{k: v for k, v in controller.items() if k == "estimator"}))
        assert not np.array_equal(plain.inputs, ref.inputs)
    b = build(cfg)
    ctrl = b.controller
    fimc = FastIMC.from_reference(build(cfg).controller)
    plant, state = b.plant, b.plant.initial_state()
    cooling = 0
    for t in range(cfg.steps):
        y = plant.output(state) + b.noise[t]
        u_r, i_r = ctrl.step(y, b.reference[t + 1])
        u_f, i_f = fimc.step(y, b.reference[t + 1])
        _close(u_r, u_f)
        assert i_r.unreachable == i_f.unreachable, t
        cooling += ctrl.solver._cooldown > 0
        state = plant.step(state, u_r)
    if controller.get("newton_restart_cooldown", 0):
        assert cooling > 10


@pytest.mark.parametrize("noise", [None, 20])
def test_heat_exchanger_whole_run_bit_for_bit(noise):
    """The paper's plant, noise-free and at 20 dB, unreachable targets included: every
    recorded signal, flag and metric of the two engines is identical."""
    d = copy.deepcopy(HEAT_EXCHANGER)
    if noise is not None:
        d["plant"]["noise_snr_db"] = noise
    cfg = _cfg(d)
    ref = run(cfg, record_parameters=True)
    fast = engine.run(cfg, "fast", record_parameters=True)
    n_exc = int(np.sum(ref.flags["exciting"]))
    assert n_exc > 0 and ref.flags["unreachable"].sum() > 20   # both phases are tested
    _compare_results(ref, fast)
    _close(ref.parameters, fast.parameters)


def test_simulate_fast_accepts_reference_controller():
    cfg = _cfg(HAMMERSTEIN)
    b = build(cfg)
    ref = simulate(b.plant, b.controller, b.reference, b.noise, cfg.steps, b.warmup)
    b2 = build(cfg)
    fast = simulate_fast(b2.plant, b2.controller, b2.reference, b2.noise, cfg.steps,
                         b2.warmup)
    _compare_results(ref, fast)


def test_closed_loops_take_the_step_as_a_function_not_a_linked_copy():
    """The loops are compiled with the controller step as a first-class function
    (``prepare.SIGNATURES``): a loop typed on the step's dispatcher would link a second
    copy of the step's machine code into the loop (and cost a cold start its compile)."""
    from numba import types
    from umodel.fast.prepare import SIGNATURES, compile_entry
    cfg = _cfg(HAMMERSTEIN)
    engine.run(cfg, "fast")
    engine.run_many([cfg, cfg.with_overrides(seed=4)], "fast")
    compile_entry("closed_loop")
    assert K.closed_loop.signatures
    for sig in K.closed_loop.signatures:
        assert isinstance(sig[0], types.FunctionType), sig[0]
        assert sig[1] == types.int64                 # the inverse's address
    assert isinstance(SIGNATURES["closed_loop"][0], types.FunctionType)
    # the step, in turn, takes the inverse's address, not its code
    assert K.imc_step.signatures and all(sig[4] == types.int64
                                         for sig in K.imc_step.signatures)


# ------------------------------------------------------------------ batches
def test_batch_equals_single_runs():
    cfgs = [_cfg(UMODEL_PLANT, estimator="nlms", learning_rate=lr).with_overrides(seed=s)
            for s, lr in [(0, 0.5), (1, 0.3), (2, 0.8)]]
    cfgs.append(_cfg(HAMMERSTEIN))
    batch = engine.run_many(cfgs, "fast")
    for cfg, res in zip(cfgs, batch):
        one = engine.run(cfg, "fast", record_parameters=False)
        assert np.array_equal(one.output, res.output)
        assert np.array_equal(one.inputs, res.inputs)
        assert one.tracking == res.tracking


def test_a_controller_given_twice_to_a_batch_runs_twice_from_its_state():
    """The batch runs each controller on its own state, on threads; the same controller
    given twice runs twice from the state it had (a copy for the second), never two
    threads on one state, and keeps the last run's state."""
    from umodel.fast import simulate_batch
    b = build(_cfg(UMODEL_PLANT, estimator="nlms", learning_rate=0.5))
    c = FastIMC.from_reference(b.controller, info=False)
    one = FastIMC.from_reference(build(_cfg(UMODEL_PLANT, estimator="nlms",
                                            learning_rate=0.5)).controller, info=False)
    single = simulate_fast(b.plant, one, b.reference, b.noise, 200, 0,
                           record_parameters=False)
    res = simulate_batch([b.plant] * 3, [c] * 3, [b.reference] * 3, [b.noise] * 3, 200)
    for r in res:
        assert np.array_equal(r.output, single.output)
        assert np.array_equal(r.inputs, single.inputs)
    assert np.array_equal(c._S, one._S, equal_nan=True)
    assert np.array_equal(c._I, one._I)


def test_fallback_for_what_is_not_compiled():
    """The SISO roots inverse goes through the reference path unchanged, alone and in a
    batch, with one line saying why."""
    roots = _cfg(HAMMERSTEIN, inverse="roots")
    said = []
    assert (engine.run(roots, "auto", False, notify=said.append).tracking
            == run(roots, record_parameters=False).tracking)
    assert len(said) == 1 and "Python reference" in said[0], said
    pid = _cfg(HAMMERSTEIN, type="pid", kp=0.5, ki=0.2, kd=0.0)
    many = engine.run_many([pid, roots], "auto")
    assert many[1].tracking == run(roots).tracking
    _close(run(pid).output, many[0].output, 1e-12)


# -------------------------------------------------------- plain Python kernels
_SCRIPT = """
import json, numpy as np, copy
from umodel.config import parse_config, run_config as run
from umodel import engine
import umodel.fast.kernels as K
cfg = parse_config(json.loads({cfg!r}))
ref, fast = run(cfg), engine.run(cfg, "fast")
print(json.dumps({{"jit": hasattr(K.imc_step, "signatures"),
                  "dy": float(np.max(np.abs(ref.output - fast.output))),
                  "du": float(np.max(np.abs(ref.inputs - fast.inputs)))}}))
"""


def test_kernels_run_as_plain_python():
    d = copy.deepcopy(UMODEL_PLANT)
    d["steps"] = 90
    d["controller"] = {"estimator": "rls", "excitation_steps": 50}
    env = dict(os.environ, NUMBA_DISABLE_JIT="1")
    out = subprocess.run([sys.executable, "-c", _SCRIPT.format(cfg=json.dumps(d))],
                         env=env, capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    got = json.loads(out.stdout.strip().splitlines()[-1])
    assert got["jit"] is False
    assert got["dy"] < 1e-9 and got["du"] < 1e-9


def test_compiled_code_is_cached_in_the_user_cache_not_beside_the_sources(tmp_path):
    """numba's default cache is a __pycache__ folder beside the sources: inside
    site-packages for an installed umodel, where pip uninstall leaves it behind as an
    empty namespace package that hides the next install. umodel's kernels (the fast path
    and the robot arm's) cache under $UMODEL_CACHE_DIR/numba instead, $NUMBA_CACHE_DIR
    wins, and numba's setting is restored for other code (a fresh process for each)."""
    code = ("import json\n"
            "from umodel.fast import kernels as K\n"
            "from umodel.plants import arm_dynamics as R\n"
            "from numba.core import config\n"
            "arm = [getattr(R, name) for name in R._KERNELS]\n"
            "print(json.dumps({'fast': K.imc_step._cache._cache_path,\n"
            "                  'solve': K.newton_solve._cache._cache_path,\n"
            "                  'arm': sorted(f._cache._cache_path for f in arm),\n"
            "                  'config': config.CACHE_DIR}))\n")
    base = {k: v for k, v in os.environ.items() if k not in ("NUMBA_CACHE_DIR",
                                                              "NUMBA_DISABLE_JIT")}
    for numba_dir in (None, tmp_path / "mine"):
        env = dict(base, UMODEL_CACHE_DIR=str(tmp_path / "u"))
        if numba_dir is not None:
            env["NUMBA_CACHE_DIR"] = str(numba_dir)
        r = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True,
                           text=True, timeout=120, cwd=tmp_path)
        assert r.returncode == 0, r.stderr
        out = json.loads(r.stdout)
        root = str(numba_dir if numba_dir is not None else tmp_path / "u" / "numba")
        assert out["arm"], "no cached robot-arm kernels found"
        for path in [out["fast"], out["solve"], *out["arm"]]:
            assert path.startswith(root + os.sep), path
        assert out["config"] == ("" if numba_dir is None else str(numba_dir))
