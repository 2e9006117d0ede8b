"""Structure chosen from data (umodel/control/structure.py, T1)."""

import numpy as np

from umodel.control import IMCConfig, UModelIMC
from umodel.model import A0Spec, UModel
from umodel.control.structure import (OutputPolyUModel, candidate_models, describe,
                                    regressor_matrix, select_structure)
from umodel.plants import HammersteinPlant
from umodel.simulation import simulate


def _staircase(rng, n, lo, hi, hold=4):
    levels = rng.uniform(lo, hi, -(-n // hold))
    return np.repeat(levels, hold)[:n]


def _open_loop(plant, U):
    """The plant's outputs ``y(0..len(U))`` under the inputs ``U``, open loop."""
    x, Y = plant.initial_state(), []
    for u in U:
        Y.append(plant.output(x))
        x = plant.step(x, u)
    Y.append(plant.output(x))
    return Y


def test_selection_recovers_a_known_hammerstein_structure():
    """Data of a plant that is itself a U-model of degree 2 with two output lags and
    no input lag: the least structure that fits it exactly wins (T1's tie rule)."""
    rng = np.random.default_rng(0)
    plant = HammersteinPlant.from_arrays([[0.0, 1.0, 0.5]], [[[0.5]], [[-0.2]]],
                                         [[[1.0]]], [-1.0], [1.0])
    U = _staircase(rng, 200, -0.8, 0.8)[:, None]
    Y = _open_loop(plant, U)
    choice = select_structure(np.array(Y), U, np.zeros(1), None, candidate_models(1, 1))
    d = describe(choice.model)
    assert (d["degree"], d["output_lags"], d["input_lags"],
            d["output_monomial_degree"]) == (2, 2, 0, 0)
    assert choice.validation_error < 1e-12


def test_selection_finds_output_nonlinear_dynamics():
    """Narendra & Parthasarathy (1990) Example 2, y(t+1) = y y1 (y + 2.5) / (1 + y^2 +
    y1^2) + u: nonlinear in past outputs, so the monomial features must win, and by a
    wide margin over every A_0 linear in past outputs."""
    rng = np.random.default_rng(1)
    U = _staircase(rng, 240, -1.5, 1.5)
    Y = [0.0, 0.0]
    for u in U:
        y, y1 = Y[-1], Y[-2]
        Y.append(y * y1 * (y + 2.5) / (1 + y * y + y1 * y1) + u)
    Y = np.array(Y[1:])[:, None]
    Y = Y + 0.01 * rng.standard_normal(Y.shape)
    lo, hi = Y.min(), Y.max()
    from umodel.model import Normalisation
    norm = Normalisation(np.array([0.5 * (lo + hi)]), np.array([0.5 * (hi - lo)]))
    choice = select_structure(Y, U[:, None], np.zeros(1), norm, candidate_models(1, 1))
    assert isinstance(choice.model, OutputPolyUModel)
    linear = min(v for d, v in choice.table if d["output_monomial_degree"] == 0)
    assert choice.validation_error < 0.2 * linear


def test_regressor_matrix_is_the_controllers_regressor():
    """The batch regressors of the selection are the ones the controller builds, sample
    for sample, during the start-up (Eq. 15)."""
    plant = HammersteinPlant.from_arrays([[0.0, 1.0, 0.3]], [[[0.4]]], [[[1.0]], [[0.3]]],
                                         [-1.0], [1.0])
    model = UModel(1, 1, 2, A0Spec("arx", 2, 2))
    cfg = IMCConfig(degree=2, a0=model.a0, excitation_steps=60)
    ctrl = UModelIMC(model, cfg, [-1.0], [1.0], np.random.default_rng(2),
                     u_rest=np.zeros(1))
    r = np.zeros((61, 1))
    res = simulate(plant, ctrl, r)
    Phi = regressor_matrix(model, res.measured, res.inputs[:-1], np.zeros(1), None)
    np.testing.assert_array_equal(Phi, res.regressors[:-1])


def test_selecting_controller_equals_one_configured_with_the_choice():
    """After the start-up, a controller that chose its structure holds the parameters a
    controller configured with that structure from the start holds (replay, T1)."""
    plant = HammersteinPlant.from_arrays([[0.0, 1.0, 0.5]], [[[0.5]], [[-0.2]]],
                                         [[[1.0]]], [-1.0], [1.0])
    r = np.full((131, 1), 1.0)
    v = 0.01 * np.random.default_rng(5).standard_normal((130, 1))
    base = dict(excitation_steps=120, estimator="rls", learning_rate=0.999)
    sel = UModelIMC(UModel(1, 1), IMCConfig(structure="select", **base), [-1.0], [1.0],
                    np.random.default_rng(3), u_rest=np.zeros(1))
    res = simulate(plant, sel, r, v)
    assert res.info["structure"] == describe(sel.model)
    chosen = sel.model
    fixed = UModelIMC(chosen, IMCConfig(degree=chosen.degree, a0=chosen.a0, **base),
                      [-1.0], [1.0], np.random.default_rng(3), u_rest=np.zeros(1))
    res2 = simulate(plant, fixed, r, v, record_parameters=True)
    np.testing.assert_allclose(sel.theta, fixed.theta, rtol=1e-9, atol=1e-10)
    np.testing.assert_allclose(res.inputs, res2.inputs, rtol=1e-9, atol=1e-10)


def _np2_data(seed=1):
    rng = np.random.default_rng(seed)
    U = _staircase(rng, 240, -1.5, 1.5)
    Y = [0.0, 0.0]
    for u in U:
        y, y1 = Y[-1], Y[-2]
        Y.append(y * y1 * (y + 2.5) / (1 + y * y + y1 * y1) + u)
    Y = np.array(Y[1:])[:, None] + 0.01 * rng.standard_normal((len(Y) - 1, 1))
    from umodel.model import Normalisation
    lo, hi = Y.min(), Y.max()
    return Y, U[:, None], Normalisation(np.array([0.5 * (lo + hi)]),
                                        np.array([0.5 * (hi - lo)]))


def test_guard_keeps_the_configured_structure_unless_another_is_clearly_better():
    """T2: on data of a plain cubic Hammerstein plant the configured structure (degree 3,
    lags 2/1) fits as well as any smaller one, so it is kept where T1 alone would pick
    the fewest parameters; on the rational plant of Example 2 the output monomials
    predict more than 4 times better, and replace it."""
    from umodel.control.structure import GUARD
    fixed = UModel(1, 1, 3, A0Spec("arx", 2, 1))
    rng = np.random.default_rng(0)
    plant = HammersteinPlant.from_arrays([[0.0, 1.0, 0.0, 0.5]], [[[0.5]], [[-0.2]]],
                                         [[[1.0]]], [-1.0], [1.0])
    U = _staircase(rng, 200, -0.8, 0.8)[:, None]
    Y = _open_loop(plant, U)
    Y = np.array(Y) + 0.01 * rng.standard_normal((len(Y), 1))
    free = select_structure(Y, U, np.zeros(1), None, candidate_models(1, 1))
    guarded = select_structure(Y, U, np.zeros(1), None, candidate_models(1, 1), fixed=fixed)
    assert free.model != fixed                       # T1 alone: fewer parameters
    assert guarded.model == fixed
    Y, U, norm = _np2_data()
    guarded = select_structure(Y, U, np.zeros(1), norm, candidate_models(1, 1), fixed=fixed)
    assert isinstance(guarded.model, OutputPolyUModel)
    v_fixed = [v for d, v in guarded.table if d == describe(fixed)][0]
    assert guarded.validation_error < (1 - GUARD) * v_fixed
