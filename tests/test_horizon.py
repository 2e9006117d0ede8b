"""The receding-horizon U-model controller (umodel/control/horizon.py, H1-H4)."""

import numpy as np
import pytest

from umodel.config import parse_config
from umodel.control import IMCConfig, UModelIMC
from umodel.control.horizon import (HorizonOptions, HorizonSolver, UModelPredictor,
                                    block_starts)
from umodel.errors import ConfigError
from umodel.inversion import NewtonSolver
from umodel.model import A0Spec, Normalisation, UModel
from umodel.control.structure import OutputPolyUModel
from umodel.plants import HammersteinPlant
from umodel.simulation import simulate


def _fd_sensitivities(pred, U, h=1e-6):
    """Central differences of the prediction: an independent check of (H4)."""
    N, m = U.shape
    S = np.zeros((N, pred.model.p, N, m))
    for i in range(N):
        for j in range(m):
            Up, Um = U.copy(), U.copy()
            Up[i, j] += h
            Um[i, j] -= h
            S[:, :, i, j] = (pred.predict(Up) - pred.predict(Um)) / (2 * h)
    return S


@pytest.mark.parametrize("model", [
    UModel(2, 2, 3, A0Spec("arx", 2, 1)),
    UModel(2, 2, 3, A0Spec("arx+rbf", 2, 2, 3, 1.0)),
    UModel(1, 1, 4, A0Spec("rbf", rbf_neurons=3)),
    OutputPolyUModel(2, 2, 2, A0Spec("arx", 2, 1), y_degree=3, y_lags=2),
])
def test_h4_sensitivities_match_finite_differences(model):
    rng = np.random.default_rng(1)
    theta = 0.3 * rng.standard_normal((model.p, model.n_features))
    norm = Normalisation(rng.uniform(-0.2, 0.2, model.p), rng.uniform(1, 2, model.p))
    Ly = max(model.a0.na, 1)
    pred = UModelPredictor(model, theta, norm, rng.standard_normal((Ly, model.p)),
                           rng.standard_normal((max(model.a0.nb, 1), model.m)),
                           rng.standard_normal(model.p) * 0.1)
    U = rng.uniform(-1, 1, (6, model.m))
    ym, S = pred.predict(U, sensitivities=True)
    np.testing.assert_allclose(ym, pred.predict(U), rtol=0, atol=1e-12)
    np.testing.assert_allclose(S, _fd_sensitivities(pred, U), rtol=0, atol=1e-7)


def test_linear_and_general_predictions_agree():
    """The vectorised ARX path and the feature-by-feature path are one prediction."""
    rng = np.random.default_rng(2)
    model = UModel(2, 3, 3, A0Spec("arx", 3, 2))
    theta = 0.3 * rng.standard_normal((2, model.n_features))
    pred = UModelPredictor(model, theta, None, rng.standard_normal((3, 2)),
                           rng.standard_normal((2, 3)), rng.standard_normal(2))
    U = rng.uniform(-1, 1, (7, 3))
    y1, S1 = pred._predict_linear(U, True)
    y2, S2 = pred._predict_general(U, True)
    np.testing.assert_allclose(y1, y2, atol=1e-12)
    np.testing.assert_allclose(S1, S2, atol=1e-12)


def test_horizon_one_equals_the_one_step_inverse():
    """N = 1, lambda = 0: (H1) is ||E - Y_m(t+1)(U)||^2, whose minimiser is Eq. 7's root;
    the Newton solver of umodel.inversion is the independent reference."""
    rng = np.random.default_rng(3)
    model = UModel(1, 1, 3, A0Spec("arx", 2, 1))
    lo, hi = np.array([-1.0]), np.array([1.0])
    n0 = model.n_features0
    for _ in range(30):
        theta = np.zeros((1, model.n_features))
        theta[0, :n0] = rng.uniform(-0.5, 0.5, n0)
        # a monotone cubic on [-1, 1]: one root, reached from any start
        theta[0, n0:] = [rng.uniform(0.5, 2), rng.uniform(-0.2, 0.2), rng.uniform(0, 0.3)]
        y_hist, u_hist = rng.standard_normal((2, 1)), rng.uniform(-1, 1, (1, 1))
        c, A = model.split(theta, model.features0(y_hist, u_hist))
        target = UModel.evaluate(c, A, rng.uniform(-0.9, 0.9, 1))
        newton = NewtonSolver(lo, hi).solve(c, A, target, np.zeros(1))
        solver = HorizonSolver(lo, hi, HorizonOptions(1, 0.0, max_iter=40, tol=1e-15))
        pred = UModelPredictor(model, theta, None, y_hist, u_hist, np.zeros(1))
        res = solver.solve(pred, target[None, :], np.zeros(1), np.ones(1))
        assert newton.converged
        assert abs(res.u[0] - newton.u[0]) < 1e-7


def test_block_starts():
    assert block_starts(5, 12).tolist() == [0, 1, 2, 3, 4]
    b = block_starts(80, 12)
    assert b[0] == 0 and b[1] == 1 and np.all(np.diff(b) > 0) and b[-1] < 80


def _nmp_plant():
    # y(t+1) = 0.6 y(t) + u(t) - 1.6 u(t-1): zero of 1 - 1.6 z^-1 at z = 1.6 (outside the
    # unit circle), steady-state gain (1 - 1.6) / (1 - 0.6) = -1.5 opposite to the
    # one-step gain +1
    return HammersteinPlant.from_arrays([[0.0, 1.0]], [[[0.6]]], [[[1.0]], [[-1.6]]],
                                        [-1.0], [1.0])


def _exact_controller(plant, horizon, move_weight=0.0, rate=None):
    model = UModel(1, 1, 1, A0Spec("arx", 1, 1))
    theta = model.theta_from_blocks(c0=[0.0], a=[[[0.6]]], b_powers=[[[[-1.6]]]],
                                    coefficients=[[[1.0]]])
    cfg = IMCConfig(degree=1, a0=model.a0, estimator="rls", learning_rate=1.0,
                    rls_p0=1e-9, excitation_steps=0, feedback_filter=0.1,
                    regressor_outputs="measured",
                    horizon=HorizonOptions(horizon, move_weight, u_rate_max=rate))
    ctrl = UModelIMC(model, cfg, plant.u_min, plant.u_max, np.random.default_rng(0),
                     u_rest=np.zeros(1), theta0=theta)
    ctrl._y_lo, ctrl._y_hi = np.array([-1.0]), np.array([1.0])   # W_e's output scale
    return ctrl


def _nmp_reference(n=301):
    levels = np.array([0.0, -0.6, 0.45, -0.3, 0.6])
    return levels[np.minimum(np.arange(n) // 60, 4)][:, None]


def test_exact_model_horizon_tracks_a_non_minimum_phase_plant():
    """With the true model, the one-step inverse (N = 1) of an NMP plant is unstable and
    ends on a limit; the horizon controller tracks (README limitation, H1)."""
    plant = _nmp_plant()
    r = _nmp_reference()
    one = simulate(plant, _exact_controller(plant, 1), r, warmup=50)
    hor = simulate(plant, _exact_controller(plant, 15, 1e-3), r, warmup=50)
    assert one.metrics["relative_rmse"][0] > 0.5
    assert hor.metrics["relative_rmse"][0] < 0.2
    assert not hor.diverged


def test_rate_limit_and_preview():
    plant = _nmp_plant()
    r = _nmp_reference()
    res = simulate(plant, _exact_controller(plant, 15, 1e-3, rate=(0.05,)), r[:121],
                   warmup=50)
    du = np.abs(np.diff(np.vstack([np.zeros((1, 1)), res.inputs]), axis=0))
    assert np.max(du) <= 0.05 + 1e-12
    # with the reference previewed the input moves before the first step at t = 60
    # (the model's inverse response needs it to); without preview it cannot
    ctrl = _exact_controller(plant, 15, 1e-3)
    with_preview = simulate(plant, ctrl, r[:71])
    assert np.max(np.abs(with_preview.inputs[48:59])) > 0.01

    class NoPreview:
        def __init__(self, c):
            self.c = c

        def step(self, y, r_next):
            return self.c.step(y, r_next)

    blind = simulate(plant, NoPreview(_exact_controller(plant, 15, 1e-3)), r[:71])
    assert np.max(np.abs(blind.inputs[48:59])) < 1e-9


def test_config_keys_and_errors():
    base = {"steps": 10, "plant": {"type": "hammerstein", "poly": [[0, 1]], "a": [[[0.5]]],
                                   "b": [[[1.0]]], "u_min": [-1], "u_max": [1]},
            "reference": {"type": "steps", "levels": [[0.5]], "hold": 5}}
    cfg = parse_config({**base, "controller": {"horizon": 12, "move_weight": 0.1,
                                               "u_rate_max": 0.2, "horizon_moves": 4}})
    h = cfg.controller["imc"].horizon
    assert (h.horizon, h.move_weight, h.u_rate_max, h.moves) == (12, 0.1, (0.2,), 4)
    for bad, key in [({"horizon": 0}, "controller.horizon"),
                     ({"move_weight": -1}, "controller.move_weight"),
                     ({"u_rate_max": [0.1, 0.2]}, "controller.u_rate_max"),
                     ({"structure": "auto"}, "controller.structure"),
                     ({"supervisor": 1}, "controller.supervisor")]:
        with pytest.raises(ConfigError) as e:
            parse_config({**base, "controller": bad})
        assert key in str(e.value)


def test_compiled_path_claims_the_layers_it_covers():
    from umodel.control.supervisor import SupervisorOptions
    from umodel.fast.layout import supports_controller
    assert supports_controller(IMCConfig())
    # the horizon is compiled for an ARX A_0 (umodel/fast/horizon.py), not with RBF
    assert supports_controller(IMCConfig(horizon=HorizonOptions(5)))
    assert not supports_controller(IMCConfig(horizon=HorizonOptions(5),
                                             a0=A0Spec("arx+rbf", 2, 1, 3, 1.0)))
    # the supervisor is compiled (tests/test_fast_supervisor.py)
    assert supports_controller(IMCConfig(supervisor=SupervisorOptions(True)))
    assert not supports_controller(IMCConfig(structure="select"))
