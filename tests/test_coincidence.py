"""The held-input inverse (umodel/control/coincidence.py, C1-C3)."""

import numpy as np
import pytest

from umodel.control import IMCConfig, UModelIMC
from umodel.control.coincidence import (arx_blocks, coincidence_point, held_input_polynomial,
                                        held_inverse_polynomial, steady_state_gain)
from umodel.control.horizon import UModelPredictor
from umodel.control.supervisor import SupervisorOptions
from umodel.errors import ParameterError
from umodel.fast.layout import supports_controller
from umodel.model import A0Spec, Normalisation, UModel
from umodel.plants import HammersteinPlant
from umodel.simulation import simulate


def _random_model(p, m, M, na, nb, seed):
    g = np.random.default_rng(seed)
    model = UModel(p, m, M, A0Spec("arx", na, nb))
    theta = 0.3 * g.standard_normal((p, model.n_features))
    y_hist = g.standard_normal((max(na, 1), p))
    u_hist = g.uniform(-1, 1, (max(nb, 1), m))
    return model, theta, y_hist, u_hist


@pytest.mark.parametrize("p,m,M,na,nb", [(1, 1, 3, 2, 1), (2, 2, 2, 2, 2), (2, 3, 3, 1, 0)])
def test_one_sample_ahead_is_eq7(p, m, M, na, nb):
    """N = 1: the polynomial is Eq. 7's ``(c, A)`` of UModel.split."""
    model, theta, y_hist, u_hist = _random_model(p, m, M, na, nb, 1)
    c, A = model.split(theta, model.features0(y_hist, u_hist))
    f, G = held_input_polynomial(*arx_blocks(theta, p, m, M, na, nb), y_hist, u_hist,
                                 np.zeros(p), 1)
    np.testing.assert_allclose(f[0], c, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(G[0], A, rtol=1e-12, atol=1e-12)


@pytest.mark.parametrize("p,m,M,na,nb", [(1, 1, 3, 2, 1), (2, 2, 2, 2, 2), (2, 2, 3, 1, 0)])
def test_polynomial_is_the_prediction_with_the_input_held(p, m, M, na, nb):
    """(C2) against an independent prediction: the horizon controller's model run
    forward sample by sample (H3) with the same input held."""
    model, theta, y_hist, u_hist = _random_model(p, m, M, na, nb, 2)
    d_f = np.linspace(-0.1, 0.2, p)
    N = 6
    f, G = held_input_polynomial(*arx_blocks(theta, p, m, M, na, nb), y_hist, u_hist,
                                 d_f, N)
    U = np.random.default_rng(3).uniform(-1, 1, m)
    pred = UModelPredictor(model, theta, Normalisation.identity(p), y_hist, u_hist, d_f)
    Y = pred.predict(np.tile(U, (N, 1)))
    for k in range(N):
        np.testing.assert_allclose(UModel.evaluate(f[k], G[k], U), Y[k], rtol=1e-10,
                                   atol=1e-10)


def _siso(a, b0, b1, gain=1.0):
    """``y(t+1) = a y(t) + gain (b0 U(t) + b1 U(t-1))``, degree 1, as a U-model."""
    model = UModel(1, 1, 1, A0Spec("arx", 1, 1))
    theta = model.theta_from_blocks(c0=[0.0], a=[[[a]]], b_powers=[[[[b1 * gain]]]],
                                    coefficients=[[[b0 * gain]]])
    return model, theta


def test_steady_state_gain_and_coincidence_point_by_hand():
    """``y(t+1) = 0.5 y(t) - 0.5 U(t) + 1.5 U(t-1)`` (zero at 3, non-minimum phase).
    Step response by hand: s_0 = -0.5, s_1 = 0.5 s_0 + 1 = 0.75, s_2 = 0.5 s_1 + 1 =
    1.375; steady state (b0 + b1) / (1 - a) = 2. With FRACTION 0.5 the first s_k of the
    steady state's sign and at least 1 is s_2: N = 3."""
    model, theta = _siso(0.5, -0.5, 1.5)
    c0, a, B, A = arx_blocks(theta, 1, 1, 1, 1, 1)
    S = steady_state_gain(a, B, A, np.array([0.3]))
    np.testing.assert_allclose(S, [[2.0]], rtol=1e-12)
    _, G = held_input_polynomial(c0, a, B, A, np.zeros((1, 1)), np.zeros((1, 1)),
                                 np.zeros(1), 5)
    np.testing.assert_allclose(G[:3, 0, 0, 0], [-0.5, 0.75, 1.375], rtol=1e-12)
    assert coincidence_point(G, np.array([0.3]), S, 0.5) == 3
    _, _, N = held_inverse_polynomial(theta, 1, 1, 1, 1, 1, np.zeros((1, 1)),
                                      np.zeros((1, 1)), np.zeros(1), np.array([0.3]),
                                      fraction=0.5)
    assert N == 3


def test_minimum_phase_and_unstable_models_keep_eq7():
    """No inverse response (zero at -0.5) or an unstable output recursion: N = 1."""
    for a, b0, b1 in [(0.5, 1.0, 0.5), (1.2, -0.5, 1.5)]:
        model, theta = _siso(a, b0, b1)
        _, _, N = held_inverse_polynomial(theta, 1, 1, 1, 1, 1, np.zeros((1, 1)),
                                          np.zeros((1, 1)), np.zeros(1), np.array([0.0]))
        assert N == 1


def _nmp_plant():
    # y(t+1) = 0.5 y(t) - 0.5 u(t) + 1.5 u(t-1), u in [-1, 1]: steady-state gain 2
    return HammersteinPlant.from_arrays([[0.0, 1.0]], [[[0.5]]], [[[-0.5]], [[1.5]]],
                                        [-1.0], [1.0])


def _run(inverse):
    model, theta = _siso(0.5, -0.5, 1.5)
    # Eq. 7's inverse itself: the supervisor's hand-over to the horizon (S4) is off
    cfg = IMCConfig(degree=1, a0=model.a0, estimator="rls", learning_rate=0.999,
                    excitation_steps=0, inverse=inverse,
                    supervisor=SupervisorOptions(handover=0))
    ctrl = UModelIMC(model, cfg, [-1.0], [1.0], np.random.default_rng(0),
                     u_rest=np.zeros(1), theta0=theta)
    ref = np.where(np.arange(401) < 200, 0.8, -0.8)[:, None]
    return simulate(_nmp_plant(), ctrl, ref, warmup=0)


def test_held_inverse_tracks_a_non_minimum_phase_plant_that_eq7_cannot():
    """With the exact model: Eq. 7's inverse of the zero at 3 is unstable and ends on
    the limits; the held inverse settles on both set points (the plant's steady state
    at u = +-0.4 is +-0.8)."""
    one_step = _run("newton")
    held = _run("coincidence")
    assert np.mean(np.abs(one_step.inputs[100:, 0]) >= 1.0) > 0.5
    for a, b in [(150, 200), (350, 400)]:
        assert np.max(np.abs(held.reference[a:b] - held.output[a:b])) < 0.02
    assert np.all(np.abs(held.inputs[150:, 0]) < 1.0)
    assert held.summary()["coincidence"]["held_fraction"] > 0.5


def test_coincidence_needs_arx_and_is_not_compiled():
    model = UModel(1, 1, 2, A0Spec("rbf"))
    with pytest.raises(ParameterError, match="IMCConfig.inverse"):
        UModelIMC(model, IMCConfig(degree=2, a0=model.a0, inverse="coincidence"), [-1.0],
                  [1.0], np.random.default_rng(0))
    assert not supports_controller(IMCConfig(inverse="coincidence"))


@pytest.mark.parametrize("a0", ["rbf", "arx+rbf"])
def test_coincidence_without_an_arx_a0_is_a_config_error(run_cli, tmp_path, a0):
    """The held-input inverse needs the ARX part of A_0: a run file asking for it with
    another A_0 is exit 2 naming the key, before anything runs."""
    path = tmp_path / "run.toml"
    path.write_text('steps = 200\n[plant]\ntype = "heat-exchanger"\n'
                    '[reference]\ntype = "reachable-steps"\nhold = 100\n'
                    f'[controller]\ntype = "umodel-imc"\ninverse = "coincidence"\na0 = "{a0}"\n')
    status, _, err = run_cli("simulate", path)
    assert status == 2 and err.startswith("umodel simulate: error: controller.inverse:"), err
