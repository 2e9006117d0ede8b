"""Choices of the IMC loop that the paper leaves open: lost readings, divergence,
the start-up length, probing a stuck input, and the Newton restart cooldown."""

from __future__ import annotations

import numpy as np
import pytest

from conftest import umodel_2x2_plant
from umodel.config.run import start_up_length
from umodel.control import IMCConfig, UModelIMC
from umodel.errors import ParameterError
from umodel.inversion import NewtonOptions, NewtonSolver
from umodel.model import A0Spec, UModel
from umodel.plants import UModelPlant
from umodel.signals import reachable_steps
from umodel.simulation import simulate


def _true_model_controller(plant, **cfg):
    model = plant.structure()
    imc = IMCConfig(degree=model.degree, a0=model.a0, estimator="nlms", learning_rate=0.5,
                    excitation_steps=0, **cfg)
    return UModelIMC(model, imc, plant.u_min, plant.u_max, np.random.default_rng(0),
                     u_rest=plant.rest_input(), theta0=plant.true_theta(model)), model


def test_lost_readings_leave_a_perfect_model_perfect():
    """A NaN reading holds the input and skips the update; the model advances on its own
    prediction, so the next real reading is compared with a prediction of *that* sample.
    With the true parameters (ERRATA 2: zero model error) the estimate must not move."""
    plant = umodel_2x2_plant()
    ctl, model = _true_model_controller(plant)
    T = plant.true_theta(model)
    r = reachable_steps(plant, 40, 201, np.random.default_rng(1))
    state, lost = plant.initial_state(), {5, 6, 30, 31, 32, 77}
    held = []
    for t in range(200):
        y = plant.output(state)
        u_before = ctl.u_prev.copy()
        u, info = ctl.step(np.full(2, np.nan) if t in lost else y, r[t + 1])
        if t in lost:
            assert info.rejected and not info.updated
            held.append(np.array_equal(u, u_before))
        state = plant.step(state, u)
        np.testing.assert_allclose(ctl.theta, T, atol=1e-12)
    assert all(held)


def _diverging_lms_run(warmup):
    """LMS at mu = 3 on the 2x2 U-model plant, 400 samples: (result, reference)."""
    plant = umodel_2x2_plant()
    model = plant.structure()
    imc = IMCConfig(degree=model.degree, a0=model.a0, estimator="lms", learning_rate=3.0,
                    excitation_steps=20)
    ctl = UModelIMC(model, imc, plant.u_min, plant.u_max, np.random.default_rng(0),
                    u_rest=plant.rest_input())
    r = reachable_steps(plant, 40, 401, np.random.default_rng(1))
    return simulate(plant, ctl, r, None, 400, warmup), r


def test_divergence_declared_before_overflow():
    """LMS far past its bound (mu = 3 against eta ~ 0.1) grows the parameters geometrically;
    the loop says so as soon as the prediction leaves the measured scale by 1e6."""
    res, _ = _diverging_lms_run(warmup=0)
    assert res.diverged and res.diverged_at < 100
    k = res.diverged_at
    assert np.all(np.isfinite(res.parameters[:k + 1])) and np.all(np.isfinite(res.output))


def test_diverged_controller_leaves_the_loop_and_the_input_is_held():
    """After the controller declares divergence the run goes on to its end with the input
    of that sample held (a supervisor's trip), so the metrics are numbers over the whole
    window: the plant's tracking with the controller out of the loop."""
    res, r = _diverging_lms_run(warmup=100)
    k = res.diverged_at
    assert res.diverged and k < 100 and res.steps == 400
    assert np.all(res.inputs[k:] == res.inputs[k])                  # held
    assert np.all(np.isnan(res.model_output[k + 1:]))              # controller out
    assert not any(f[k + 1:].any() for f in res.flags.values())
    assert np.all(np.isnan(res.parameters[k + 1:]))
    # the metrics are those of the held input: the same numbers as computed by hand
    err = r[100:400] - res.output[100:]
    np.testing.assert_allclose(res.metrics["rmse"], np.sqrt(np.mean(err ** 2, axis=0)))
    assert all(v is not None for v in res.metrics["rmse"] + res.metrics["iae"])
    assert res.metrics["u_saturated_fraction"] is not None


def test_start_up_length_fits_in_the_first_hold():
    """``clip(3 n, 30, 300)`` samples, within the first hold, but at least ``2 n``."""
    m3 = UModel(3, 3, 3, A0Spec("arx", 2, 1))      # n = 1 + 6 + 9 + 9 = 25
    assert m3.n_features == 25
    assert start_up_length(m3, 300) == 75
    assert start_up_length(m3, 50) == 50
    assert start_up_length(m3, 10) == 50            # never below 2 n
    m2 = UModel(2, 2, 3, A0Spec("arx", 2, 1))      # the heat exchanger's model, n = 17
    assert start_up_length(m2, 300) == 51


def _hump_plant():
    """SISO U-model plant ``y = 0.5 y(t-1) + 2 u - u^2``: its steady state tops out at
    ``y = 2`` for ``u = 1`` (a turning point inside the limits [-1, 2])."""
    return UModelPlant(c0=np.zeros(1), a=np.array([[[0.5]]]),
                       coefficients=np.array([[[2.0]], [[-1.0]]]),
                       u_min=np.array([-1.0]), u_max=np.array([2.0]))


def test_probing_moves_an_input_stuck_at_an_interior_turning_point():
    """A target above the hump is unreachable: Newton stops at the turning point u = 1
    and the input would stay constant. After ``probe_after`` such samples a square wave
    of ``probe_amplitude`` of the range is added (period 4 on input 0)."""
    plant = _hump_plant()
    ctl, _ = _true_model_controller(plant, probe_after=5, probe_amplitude=0.05)
    r = np.full((61, 1), 3.0)                          # steady state 3 > 2: out of reach
    res = simulate(plant, ctl, r, None, 60, 0)
    u = res.inputs[:, 0]
    stuck = np.flatnonzero(res.flags["unreachable"])
    assert stuck.size > 20
    late = u[stuck[10]:]
    assert np.ptp(late) > 0.2                          # 2 * 0.05 * range 3 = 0.3 swing
    # without probing (and without the supervisor, which re-excites a still input with
    # the error persisting): constant
    from umodel.control.supervisor import SupervisorOptions
    off, _ = _true_model_controller(plant, probe_after=0,
                                    supervisor=SupervisorOptions(enabled=False))
    u0 = simulate(plant, off, r, None, 60, 0).inputs[:, 0]
    assert np.ptp(u0[20:]) < 1e-6


def test_restart_cooldown_skips_the_search_after_a_fruitless_one():
    """With the target out of reach (``F(u) = 2u - u^2 <= 1 < 3``) every call runs the
    global search unless a cooldown is set; with ``restart_cooldown = 3`` the search runs
    on the first call and then on every fourth."""

    class Counting(NewtonSolver):
        calls = 0

        def _restart_points(self, *args):
            Counting.calls += 1
            return super()._restart_points(*args)

    A = np.array([[[2.0]], [[-1.0]]])
    c, target = np.zeros(1), np.array([3.0])
    searches = {}
    for cooldown in (0, 3):
        solver = Counting(np.array([-1.0]), np.array([2.0]),
                          NewtonOptions(restart_cooldown=cooldown))
        per_call = []
        for _ in range(8):
            before = Counting.calls
            res = solver.solve(c, A, target, np.array([1.0]))
            assert not res.converged and abs(res.u[0] - 1.0) < 1e-3   # the turning point
            per_call.append(Counting.calls - before)
        searches[cooldown] = [k > 0 for k in per_call]
    assert searches[0] == [True] * 8
    assert searches[3] == [True, False, False, False, True, False, False, False]


def test_yprime_rules_take_one_while_exciting():
    """eq38 (mu = lr 2 eta |y'|) and eq36 (mu = lr 2 eta / |y'|) need the model's
    derivative y' (Eq. 37), which is 0 at Theta(0) = 0: eq38 would never update, eq36
    would take mu = 2e6 eta. During the start-up excitation both take y' = 1 (ERRATA 8's
    exact mean-value factor), and the model's y' from the first closed-loop sample on."""
    plant = umodel_2x2_plant()
    model = plant.structure()
    for est in ("eq38", "eq36"):
        imc = IMCConfig(degree=model.degree, a0=model.a0, estimator=est, learning_rate=0.3,
                        excitation_steps=30)
        ctl = UModelIMC(model, imc, plant.u_min, plant.u_max, np.random.default_rng(0),
                        u_rest=plant.rest_input())
        r = reachable_steps(plant, 60, 301, np.random.default_rng(1))
        res = simulate(plant, ctl, r, None, 300, 0)
        assert not res.diverged, est
        exc = res.flags["exciting"] & res.flags["updated"]
        closed = ~res.flags["exciting"] & res.flags["updated"]
        assert exc.sum() >= 25 and closed.sum() > 200
        eta, yp = res.eta[:, None], res.yprime
        np.testing.assert_array_equal(res.mu[exc], (0.3 * 2.0 * eta)[exc].repeat(2, 1))
        expect = (0.3 * 2.0 * eta * yp if est == "eq38"
                  else 0.3 * 2.0 * eta / np.maximum(yp, 1e-6))
        np.testing.assert_allclose(res.mu[closed], expect[closed], rtol=1e-15)
        assert np.all(res.mu[closed] > 0)                 # eq38 does learn
        np.testing.assert_array_equal(res.yprime[1], 0.0)  # the model's y' at Theta(0)


def test_yprime_rules_need_an_excitation():
    plant = umodel_2x2_plant()
    model = plant.structure()
    imc = IMCConfig(degree=model.degree, a0=model.a0, estimator="eq38", excitation_steps=0)
    with pytest.raises(ParameterError, match="y'") as exc:
        UModelIMC(model, imc, plant.u_min, plant.u_max, np.random.default_rng(0))
    assert exc.value.name == "IMCConfig.excitation_steps"
