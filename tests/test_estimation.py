"""Online estimation (paper Eq. 17, 21, 25, 36-38; ERRATA items 4, 6, 8) and RLS.

Includes parameter recovery on a known U-model plant (``plant.type = "umodel"``): in a
noise-free loop the estimate must converge to the plant's true parameters.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from umodel.config import build, load_config
from umodel.control import UModelIMC
from umodel.errors import ParameterError
from umodel.estimation import (LMSState, RLSState, constant, eq36, eq38, eta_of, lms_update,
                               make_rate, normalized, rls_update)
from umodel.simulation import simulate


# ------------------------------------------------------------------ Eq. 17
def test_lms_update_eq17_by_hand():
    """``theta_i <- theta_i + mu_i e_i phi^T`` (Eq. 17), one row per output."""
    theta = np.array([[1.0, 2.0, 3.0], [0.0, -1.0, 0.5]])
    phi = np.array([1.0, 0.5, -2.0])
    e = np.array([0.2, -0.4])
    mu = np.array([0.5, 0.1])
    new = lms_update(LMSState(theta), phi, e, mu).theta
    expected = np.array([[1.0 + 0.1 * 1.0, 2.0 + 0.1 * 0.5, 3.0 + 0.1 * -2.0],
                         [0.0 - 0.04 * 1.0, -1.0 - 0.04 * 0.5, 0.5 - 0.04 * -2.0]])
    np.testing.assert_allclose(new, expected, rtol=1e-15, atol=1e-15)
    np.testing.assert_array_equal(theta[0], [1.0, 2.0, 3.0])  # state in, state out


def test_parameter_error_recursion_eq21_minus_sign():
    """ERRATA 6: with ``A~ = A - A^``, Eq. 21 is ``A~(t+1) = A~(t) - mu e U^T``."""
    rng = np.random.default_rng(3)
    true = rng.normal(size=(2, 5))
    theta = rng.normal(size=(2, 5))
    phi = rng.normal(size=5)
    v = rng.normal(size=2) * 0.1
    e = true @ phi + v - theta @ phi           # a-priori error, Eq. 18 as corrected (ERRATA 5)
    mu = np.array([0.3, 0.05])
    new = lms_update(LMSState(theta), phi, e, mu).theta
    tilde, tilde_new = true - theta, true - new
    np.testing.assert_allclose(tilde_new, tilde - (mu * e)[:, None] * phi[None, :],
                               rtol=1e-13, atol=1e-13)
    # and not the printed plus sign
    assert not np.allclose(tilde_new, tilde + (mu * e)[:, None] * phi[None, :])


# ------------------------------------------------------------------ Eq. 25
def test_eta_eq25_uses_full_regressor():
    """``eta = 1 / ||phi||^2`` over the whole stacked regressor (ERRATA 4)."""
    phi = np.array([1.0, 2.0, -2.0])  # ||phi||^2 = 9
    assert eta_of(phi) == pytest.approx(1.0 / 9.0, rel=1e-15)
    assert eta_of(np.zeros(3)) == np.inf


# --------------------------------------------------- rate rules (rates.py)
def test_rate_rules_as_documented():
    """The table of :mod:`umodel.estimation.rates`: constant, NLMS, Eq. 38, Eq. 36."""
    eta, yp = 0.25, np.array([2.0, 0.5])
    np.testing.assert_allclose(constant(0.05)(eta, yp), [0.05, 0.05])
    np.testing.assert_allclose(normalized(1.5)(eta, yp), [1.5 * 0.25, 1.5 * 0.25])
    np.testing.assert_allclose(eq38(0.95)(eta, yp), 0.95 * 2 * 0.25 * np.array([2.0, 0.5]))
    np.testing.assert_allclose(eq36(0.5)(eta, yp), 0.5 * 2 * 0.25 / np.array([2.0, 0.5]))
    # |y'| keeps the rules positive; eq36 floors |y'| at 1e-6
    np.testing.assert_allclose(eq38(1.0)(eta, -yp), eq38(1.0)(eta, yp))
    np.testing.assert_allclose(eq36(1.0)(eta, np.array([0.0])), [2 * 0.25 / 1e-6])
    for name, rule in (("lms", "constant"), ("nlms", "normalized"), ("eq38", "eq38"),
                       ("eq36", "eq36")):
        r = make_rate(name, 0.7)
        assert r.rule == rule and r.lr == 0.7
    with pytest.raises(ParameterError) as exc:
        make_rate("sgd", 0.1)
    assert exc.value.name == "IMCConfig.estimator"


def test_nlms_a_posteriori_error_eq35():
    """Noise-free, ``e_p = (1 - mu/eta) e_a`` (Eq. 35 with ``y' = 1``, ERRATA 8):
    ``mu = eta`` zeroes the a-posteriori error, ``mu = 2 eta`` flips its sign."""
    rng = np.random.default_rng(4)
    true, theta, phi = rng.normal(size=(1, 4)), rng.normal(size=(1, 4)), rng.normal(size=4)
    e_a = (true - theta) @ phi
    for lr in (0.5, 1.0, 1.5, 2.0):
        mu = normalized(lr)(eta_of(phi), np.zeros(1))
        new = lms_update(LMSState(theta), phi, e_a, mu).theta
        e_p = (true - new) @ phi
        np.testing.assert_allclose(e_p, (1 - lr) * e_a, rtol=1e-12, atol=1e-12)


# --------------------------------------------------------------------- RLS
def test_rls_lam1_converges_to_least_squares():
    """With ``lam = 1`` RLS is the batch (ridge, ``P(0)^{-1}``) least-squares solution."""
    rng = np.random.default_rng(5)
    n, p, N = 4, 2, 200
    Phi = rng.normal(size=(N, n))
    true = rng.normal(size=(p, n))
    Y = Phi @ true.T + 0.1 * rng.normal(size=(N, p))
    p0 = 1e6
    state = RLSState.initial(np.zeros((p, n)), p0)
    for k in range(N):
        e = Y[k] - state.theta @ Phi[k]
        state = rls_update(state, Phi[k], e, 1.0)
    lstsq = np.linalg.lstsq(Phi, Y, rcond=None)[0].T
    np.testing.assert_allclose(state.theta, lstsq, rtol=1e-6, atol=1e-6)
    # exact identity: ridge least squares with penalty P(0)^{-1} = I / p0
    ridge = np.linalg.solve(Phi.T @ Phi + np.eye(n) / p0, Phi.T @ Y).T
    np.testing.assert_allclose(state.theta, ridge, rtol=1e-9, atol=1e-9)
    np.testing.assert_allclose(state.P, np.linalg.inv(Phi.T @ Phi + np.eye(n) / p0),
                               rtol=1e-6, atol=1e-12)


def test_rls_trace_cap_without_excitation():
    """With forgetting and a constant regressor ``P`` would wind up; its trace is capped."""
    state = RLSState.initial(np.zeros((1, 3)), 10.0)
    phi = np.array([1.0, 0.0, 0.0])
    for _ in range(500):
        state = rls_update(state, phi, np.zeros(1), 0.9)
    assert np.trace(state.P) <= state.trace_cap * (1 + 1e-12)
    assert np.all(np.isfinite(state.P))


# ------------------------------------------- parameter recovery (umodel)
def _recover(estimator, lr, steps, data_dir):
    """Noise-free U-model plant driven by the start-up excitation only (open loop)."""
    cfg = load_config(data_dir / "umodel_2x2.toml").with_overrides(steps=steps)
    b = build(cfg)
    imc = replace(b.controller.config, estimator=estimator, learning_rate=lr,
                  excitation_steps=steps)
    ctl = UModelIMC(b.model, imc, b.plant.u_min, b.plant.u_max, np.random.default_rng(7),
                    u_rest=b.plant.rest_input())
    res = simulate(b.plant, ctl, b.reference, b.noise, steps, 0)
    return res, b.true_theta


@pytest.mark.parametrize("estimator,lr,steps,tol", [
    ("rls", 1.0, 300, 1e-4),     # least squares: exact up to the P(0) prior
    ("nlms", 1.0, 3000, 1e-4),   # NLMS at mu = eta: linear convergence
])
def test_parameter_recovery_on_umodel_plant(estimator, lr, steps, tol, data_dir):
    res, true = _recover(estimator, lr, steps, data_dir)
    assert not res.diverged
    assert true is not None
    err0 = np.max(np.abs(res.parameters[0] - true))
    err = np.max(np.abs(res.parameters[-1] - true))
    assert err0 > 0.1          # it did start away from the truth
    assert err < tol, f"{estimator}: max |theta - theta_true| = {err:.3g}"


def test_parameter_recovery_in_closed_loop_rls(data_dir):
    """The default closed loop (excitation, then IMC) with RLS also finds the true theta."""
    cfg = load_config(data_dir / "umodel_2x2.toml").with_overrides(steps=400)
    b = build(cfg)
    imc = replace(b.controller.config, estimator="rls", learning_rate=1.0)
    ctl = UModelIMC(b.model, imc, b.plant.u_min, b.plant.u_max, np.random.default_rng(0),
                    u_rest=b.plant.rest_input())
    res = simulate(b.plant, ctl, b.reference, b.noise, 400, b.warmup)
    assert np.max(np.abs(res.parameters[-1] - b.true_theta)) < 1e-3
