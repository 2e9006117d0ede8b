"""The adaptive U-model IMC loop (paper Fig. 1, Eq. 7, ERRATA item 2) and its start-up."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from conftest import umodel_2x2_plant
from umodel.control import IMCConfig, UModelIMC
from umodel.model import A0Spec, UModel
from umodel.plants import UModelPlant
from umodel.signals import reachable_steps
from umodel.simulation import simulate


def _perfect_loop(plant, estimator="nlms", steps=300, hold=40, seed=0, **cfg):
    model = plant.structure()
    imc = IMCConfig(degree=model.degree, a0=model.a0, estimator=estimator,
                    learning_rate=0.5 if estimator != "rls" else 1.0, excitation_steps=0,
                    **cfg)
    ctl = UModelIMC(model, imc, plant.u_min, plant.u_max, np.random.default_rng(seed),
                    u_rest=plant.rest_input(), theta0=plant.true_theta(model))
    r = reachable_steps(plant, hold, steps + 1, np.random.default_rng(seed + 1), margin=0.15)
    return simulate(plant, ctl, r, None, steps, 0), ctl


@pytest.mark.parametrize("regressor_outputs", ["measured", "filtered"])
@pytest.mark.parametrize("estimator", ["nlms", "lms", "rls"])
def test_errata2_perfect_model_tracks_exactly(estimator, regressor_outputs):
    """ERRATA 2: with a perfect model and no disturbance, ``d = 0``, the loop is open and
    ``y(t+1) = E(t+1) = r(t+1)`` from the first controlled sample on."""
    plant = umodel_2x2_plant()
    res, ctl = _perfect_loop(plant, estimator, regressor_outputs=regressor_outputs)
    assert not res.diverged
    _assert_exact_where_reachable(res)
    # the model error is zero, so the estimate never moves and the input is the inverse
    np.testing.assert_allclose(res.model_output[1:], res.output[1:], atol=1e-9)
    np.testing.assert_allclose(ctl.theta, plant.true_theta(), atol=1e-9)
    np.testing.assert_allclose(res.target[:-1], res.reference[1:], atol=1e-12)


def _assert_exact_where_reachable(res):
    """``y(t+1) = r(t+1)`` after every step whose target was reachable in one sample.

    Levels of ``reachable-steps`` are steady states inside the limits, but a jump to a
    new level may need more input than the limits allow for one sample: those steps
    (flagged ``unreachable``, the input on a limit) may only occur where the reference
    changes, and the loop is exact again right after."""
    err = np.max(np.abs(res.reference[1:] - res.output[1:]), axis=1)   # at t + 1
    unreach = res.flags["unreachable"][:-1]
    assert np.max(err[~unreach]) < 1e-8           # Newton stops at 1e-9 (1 + |E|)
    change = np.flatnonzero(np.any(np.diff(res.reference, axis=0) != 0, axis=1))  # r(t+1) new
    near_change = np.zeros_like(unreach)
    for c in change:
        near_change[c:c + 3] = True
    near_change[:3] = True                      # from rest to the first level
    assert not np.any(unreach & ~near_change)
    assert np.sum(unreach) <= 3 * (len(change) + 1)
    assert np.all(res.flags["at_limit"][:-1][unreach])
    assert np.max(err[5:]) < 1e-8 or np.any(unreach[5:])


def test_errata2_siso_roots_inverse_tracks_exactly():
    """The same on a SISO cubic U-model plant, with the polynomial-roots inverse."""
    plant = UModelPlant(c0=np.array([0.1]), a=np.array([[[0.6]]]),
                        coefficients=np.array([[[1.0]], [[0.2]], [[0.3]]]),
                        u_min=np.array([-1.0]), u_max=np.array([1.0]))
    for inverse in ("roots", "newton"):
        res, ctl = _perfect_loop(plant, inverse=inverse)
        _assert_exact_where_reachable(res)
        np.testing.assert_allclose(ctl.theta, plant.true_theta(), atol=1e-12)


def test_constant_model_error_is_removed_by_the_feedback():
    """IMC with an offset model (``c0`` wrong by 0.3): the model error ``d`` is fed back
    (``E = r - d_f``, ERRATA 2) so the offset vanishes at steady state, even with no
    adaptation (a tiny LMS rate)."""
    plant = umodel_2x2_plant()
    model = plant.structure()
    theta0 = plant.true_theta(model)
    theta0[:, 0] += 0.3
    imc = IMCConfig(degree=2, a0=model.a0, estimator="lms", learning_rate=1e-12,
                    excitation_steps=0, feedback_filter=0.5)
    ctl = UModelIMC(model, imc, plant.u_min, plant.u_max, np.random.default_rng(0),
                    u_rest=plant.rest_input(), theta0=theta0)
    r = np.tile(plant.steady_state(np.array([0.3, -0.2])), (301, 1))
    res = simulate(plant, ctl, r, None, 300, 0)
    assert np.max(np.abs(res.reference[-50:] - res.output[-50:])) < 1e-6


def test_excitation_start_up():
    """Start-up (silent in the paper): a random staircase in the central band of the
    limits, each level held ``excitation_hold`` samples, then the loop closes."""
    plant = umodel_2x2_plant()
    model = plant.structure()
    imc = IMCConfig(degree=2, a0=model.a0, estimator="nlms", learning_rate=0.5,
                    excitation_steps=40, excitation_hold=4, excitation_band=0.5)
    ctl = UModelIMC(model, imc, plant.u_min, plant.u_max, np.random.default_rng(0),
                    u_rest=plant.rest_input())
    r = np.zeros((101, 2))
    res = simulate(plant, ctl, r, None, 100, 0)
    exc = res.flags["exciting"]
    np.testing.assert_array_equal(exc, np.arange(100) < 40)
    u = res.inputs[:40]
    assert np.all(np.abs(u) <= 0.5 + 1e-12)                 # band 0.5 of [-1, 1]
    blocks = u.reshape(10, 4, 2)
    np.testing.assert_array_equal(blocks, np.repeat(blocks[:, :1], 4, axis=1))
    assert len(np.unique(blocks[:, 0, 0])) == 10
    # default length: clip(3 n, 30, 300) with n parameters per output
    ctl2 = UModelIMC(model, replace(imc, excitation_steps=None), plant.u_min, plant.u_max,
                     np.random.default_rng(0))
    assert ctl2.n_excitation == int(np.clip(3 * model.n_features, 30, 300))


def test_non_finite_measurement_is_rejected():
    plant = umodel_2x2_plant()
    model = plant.structure()
    imc = IMCConfig(degree=2, a0=model.a0, estimator="nlms", excitation_steps=3)
    ctl = UModelIMC(model, imc, plant.u_min, plant.u_max, np.random.default_rng(0))
    for _ in range(5):
        u, _ = ctl.step(np.array([0.1, 0.2]), np.array([0.0, 0.0]))
    theta = ctl.theta.copy()
    u2, info = ctl.step(np.array([np.nan, 0.2]), np.array([0.0, 0.0]))
    assert info.rejected and not info.updated
    np.testing.assert_array_equal(u2, u)
    np.testing.assert_array_equal(ctl.theta, theta)
    u3, info = ctl.step(np.array([0.1, 0.2]), np.array([0.0, 0.0]))
    assert not info.rejected and np.all(np.isfinite(u3)) and np.all(np.isfinite(ctl.theta))


def test_step_info_timing():
    """``y_m(t)`` is the a-priori prediction by ``Theta(t-1) phi(t-1)``, ``e = y - y_m``."""
    plant = umodel_2x2_plant()
    model = plant.structure()
    imc = IMCConfig(degree=2, a0=model.a0, estimator="nlms", learning_rate=0.5,
                    excitation_steps=10)
    ctl = UModelIMC(model, imc, plant.u_min, plant.u_max, np.random.default_rng(1))
    state = plant.initial_state()
    for t in range(30):
        y = plant.output(state)
        theta_before, phi_before = ctl.theta.copy(), ctl._phi_prev
        u, info = ctl.step(y, np.array([0.5, 0.2]))
        if phi_before is not None:
            np.testing.assert_allclose(info.y_model, theta_before @ phi_before, atol=1e-12)
            np.testing.assert_allclose(info.error, y - info.y_model, atol=1e-12)
            assert info.updated
        assert np.all((u >= plant.u_min) & (u <= plant.u_max))
        state = plant.step(state, u)


def test_imc_config_is_checked():
    """The library names its own parameter (a domain error); the config layer alone turns
    it into the run file's key path."""
    from umodel.config.keys import key_of
    from umodel.errors import ParameterError
    with pytest.raises(ParameterError) as exc:
        IMCConfig(estimator="adam")
    assert exc.value.name == "IMCConfig.estimator"
    assert key_of(exc.value.name) == "controller.estimator"
    assert key_of("NewtonOptions.remedy") == "controller.singular_remedy"
    with pytest.raises(ParameterError):
        IMCConfig(estimator="rls", learning_rate=1.5)
    with pytest.raises(ParameterError):
        IMCConfig(learning_rate=-1.0)
    with pytest.raises(ParameterError):
        IMCConfig(feedback_filter=0.0)
    with pytest.raises(ParameterError):
        UModelIMC(UModel(2, 2, 2, A0Spec("constant")), IMCConfig(inverse="roots"),
                  np.zeros(2), np.ones(2), np.random.default_rng(0))
    assert IMCConfig(estimator="lms").learning_rate == 0.05


def test_heat_exchanger_short_closed_loop():
    """The paper's benchmark (Section 6.2) under the default controller, 300 samples:
    finite signals, inputs inside the limits, excitation then closed loop, a small
    model error and tracking error once the loop is closed."""
    from umodel.config import build, parse_config
    cfg = parse_config({"steps": 300, "seed": 0, "plant": {"type": "heat-exchanger"},
                        "reference": {"type": "reachable-steps", "hold": 100}})
    b = build(cfg)
    res = simulate(b.plant, b.controller, b.reference, b.noise, 300, b.warmup)
    assert not res.diverged and res.steps == 300
    assert np.all(np.isfinite(res.output)) and np.all(np.isfinite(res.inputs))
    assert np.all((res.inputs >= 0.0) & (res.inputs <= 1.0))
    n_exc = b.controller.n_excitation
    np.testing.assert_array_equal(res.flags["exciting"], np.arange(300) < n_exc)
    late = slice(n_exc + 20, 300)
    model_err = np.max(np.abs(res.output[late] - res.model_output[late]), axis=0)
    assert np.all(model_err < 1.0)                   # measured 0.26, 0.08 (outputs ~ 1-20)
    assert np.all(np.array(res.metrics["rmse"]) < 0.3)   # measured 0.067, 0.037
