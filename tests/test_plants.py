"""Plants: the paper's heat exchanger (Section 6.2), Hammerstein and U-model plants.

Covers ERRATA items 1 (timing), 10 (the non-monotone nonlinearity), 11 (reachable
levels), the U-model plant's true parameters, and one conformance check run over every
registered plant type.
"""

from __future__ import annotations

import numpy as np
import pytest

from conftest import umodel_2x2_plant
from umodel.config import PLANTS, parse_config
from umodel.model import UModel
from umodel.plants import HammersteinPlant, heat_exchanger


def _N(u):
    """Section 6.2: ``x = -31.549u + 41.732u^2 + 24.201u^3 + 68.634u^4``."""
    return -31.549 * u + 41.732 * u ** 2 + 24.201 * u ** 3 + 68.634 * u ** 4


def test_heat_exchanger_equations_by_hand():
    """Section 6.2 written out, with ``x(t) = N(u(t-1))`` (ERRATA 1)::

        y1(t) = -0.82 y1(t-1) - 0.75 y1(t-2) + 0.81 x1(t) + 0.53 x2(t)
        y2(t) = -0.61 y2(t-1) - 0.53 y2(t-2) + 0.62 x1(t) + 0.22 x2(t)
    """
    plant = heat_exchanger()
    rng = np.random.default_rng(0)
    us = rng.uniform(0, 1, size=(8, 2))
    state = plant.initial_state()
    # at rest under u = 0: N(0) = 0, so every signal is 0
    np.testing.assert_allclose(plant.output(state), [0.0, 0.0], atol=1e-15)
    y1 = [0.0, 0.0]   # y(t-1), y(t-2) of output 1
    y2 = [0.0, 0.0]
    x = np.array([0.0, 0.0])  # x(0) = N(u(-1)) = N(0)
    for t in range(len(us)):
        y1_t = -0.82 * y1[0] - 0.75 * y1[1] + 0.81 * x[0] + 0.53 * x[1]
        y2_t = -0.61 * y2[0] - 0.53 * y2[1] + 0.62 * x[0] + 0.22 * x[1]
        np.testing.assert_allclose(plant.output(state), [y1_t, y2_t], rtol=1e-12, atol=1e-12)
        state = plant.step(state, us[t])
        y1, y2 = [y1_t, y1[0]], [y2_t, y2[0]]
        x = _N(us[t])


def test_errata1_input_acts_first_on_next_output():
    """ERRATA 1: ``u(t)`` chosen after ``y(t)`` first changes ``y(t+1)``."""
    for plant in (heat_exchanger(), umodel_2x2_plant()):
        state = plant.initial_state()
        y_t = plant.output(state)
        lo = plant.step(state, plant.u_min)
        hi = plant.step(state, plant.u_max)
        # y(t) is fixed by the state alone; y(t+1) depends on u(t)
        np.testing.assert_array_equal(plant.output(state), y_t)
        assert not np.allclose(plant.output(lo), plant.output(hi))


def test_errata10_heat_exchanger_minimum():
    """ERRATA 10: ``N`` has its minimum near ``u = 0.26``, ``x ~ -4.64`` (roots of ``N'``)."""
    d = np.array([4 * 68.634, 3 * 24.201, 2 * 41.732, -31.549])   # N'(u), highest first
    r = np.roots(d)
    real = r[np.abs(r.imag) < 1e-9].real
    assert real.size == 1                         # one turning point: a global minimum
    u_star = real[0]
    assert u_star == pytest.approx(0.26, abs=0.005)
    plant = heat_exchanger()
    x_star = plant.nonlinearity(np.array([u_star, u_star]))
    np.testing.assert_allclose(x_star, [_N(u_star)] * 2, rtol=1e-12)
    assert x_star[0] == pytest.approx(-4.64, abs=0.01)
    # the default limits [0, 1] contain it: the inverse meets both branches
    assert plant.u_min[0] < u_star < plant.u_max[0]
    grid = np.linspace(0, 1, 10001)
    assert np.min(_N(grid)) >= x_star[0] - 1e-9
    # the "-24.201" variant quoted by some sources is selectable
    assert heat_exchanger(cubic=-24.201).poly[0, 3] == -24.201


def test_errata11_negative_determinant_of_steady_state_gain():
    """ERRATA 11: ``G = (I - a1 - a2)^{-1} B`` has ``det G < 0`` (by hand for Section 6.2)."""
    plant = heat_exchanger()
    G = plant.dc_gain()
    G_hand = np.array([[0.81 / (1 + 0.82 + 0.75), 0.53 / (1 + 0.82 + 0.75)],
                       [0.62 / (1 + 0.61 + 0.53), 0.22 / (1 + 0.61 + 0.53)]])
    np.testing.assert_allclose(G, G_hand, rtol=1e-12)
    assert np.linalg.det(G) < 0


def _solve_back(plant, level):
    """An input in the limits holding ``level`` at steady state: ``x = G^{-1} level``, then
    each ``u_i`` from the real roots of ``N(u) = x_i`` in ``[u_min, u_max]`` (numpy.roots)."""
    x = np.linalg.solve(plant.dc_gain(), level)
    u = []
    for i, xi in enumerate(x):
        coeffs = plant.poly[i].copy()
        coeffs[0] -= xi
        r = np.roots(coeffs[::-1])
        real = r[np.abs(r.imag) < 1e-7].real
        inside = real[(real >= plant.u_min[i] - 1e-9) & (real <= plant.u_max[i] + 1e-9)]
        if inside.size == 0:
            return None
        u.append(inside[0])
    return np.array(u)


def test_errata11_reachable_levels_are_steady_states():
    plant = heat_exchanger()
    levels = plant.reachable_levels(np.random.default_rng(1), 20)
    assert levels.shape == (20, 2)
    for level in levels:
        u = _solve_back(plant, level)
        assert u is not None, f"level {level} is not reachable"
        np.testing.assert_allclose(plant.steady_state(u), level, rtol=1e-9, atol=1e-9)
    # independent uniform levels in the same box are often not reachable
    rng = np.random.default_rng(2)
    lo, hi = levels.min(axis=0), levels.max(axis=0)
    bad = sum(_solve_back(plant, rng.uniform(lo, hi)) is None for _ in range(50))
    assert bad > 5


def _hammerstein():
    return HammersteinPlant(
        poly=np.array([[0.1, 1.0, 0.5], [0.0, 0.8, -0.3]]),
        a=np.array([[[0.5, 0.1], [0.0, 0.3]], [[-0.1, 0.0], [0.05, 0.1]]]),
        b=np.array([[[1.0, 0.2], [0.1, 0.7]], [[0.3, 0.0], [0.0, 0.2]]]),
        u_min=np.array([-1.0, -1.0]), u_max=np.array([1.0, 1.0]))


@pytest.mark.parametrize("make", [_hammerstein, heat_exchanger, umodel_2x2_plant])
def test_steady_state_matches_long_simulation(make):
    plant = make()
    u = plant.u_min + np.array([0.7, 0.35]) * (plant.u_max - plant.u_min)
    state = plant.initial_state()
    for _ in range(400):
        state = plant.step(state, u)
    np.testing.assert_allclose(plant.output(state), plant.steady_state(u), rtol=1e-9,
                               atol=1e-9)


def test_umodel_plant_true_theta_predicts_output_exactly():
    """With ``theta = true_theta`` the model's ``Theta phi(t-1)`` (Eq. 16) is the plant's
    noise-free ``y(t)`` at every step, for the layout of :meth:`UModelPlant.structure`."""
    plant = umodel_2x2_plant()
    model = plant.structure()
    assert model == UModel(2, 2, 2, model.a0) and model.a0.na == 1 and model.a0.nb == 0
    theta = plant.true_theta()
    assert theta.shape == (2, model.n_features)
    rng = np.random.default_rng(3)
    state = plant.initial_state()
    for _ in range(30):
        y = plant.output(state)
        u = rng.uniform(plant.u_min, plant.u_max)
        phi = model.regressor(model.features0(y[None, :], np.zeros((0, 2))), u)
        state = plant.step(state, u)
        np.testing.assert_allclose(model.output(theta, phi), plant.output(state), rtol=1e-12,
                                   atol=1e-12)


def test_umodel_plant_equation_by_hand():
    """``y(t) = c0 + a[0] y(t-1) + C1 u(t-1) + C2 u(t-1)^2`` (CONTRACT.md section 1)."""
    plant = umodel_2x2_plant()
    state = plant.initial_state()
    y_prev = plant.output(state)
    u = np.array([0.4, -0.7])
    state = plant.step(state, u)
    C1, C2 = plant.coefficients
    hand = plant.c0 + plant.a[0] @ y_prev + C1 @ u + C2 @ u ** 2
    np.testing.assert_allclose(plant.output(state), hand, rtol=1e-13)


# ------------------------------------------------------------ conformance
_CONFORMANCE_TABLES = {
    "heat-exchanger": {"type": "heat-exchanger"},
    "hammerstein": {"type": "hammerstein", "poly": [[0.0, 1.0, 0.2], [0.1, 0.5, -0.1]],
                    "a": [[[0.4, 0.0], [0.1, 0.3]]], "b": [[[1.0, 0.2], [0.0, 0.8]]],
                    "u_min": [-1.0, 0.0], "u_max": [1.0, 2.0]},
    "umodel": {"type": "umodel", "c0": [0.2, -0.1], "a": [[[0.5, 0.1], [0.0, 0.4]]],
               "coefficients": [[[1.0, 0.3], [0.2, 0.8]], [[0.3, 0.0], [0.0, -0.2]]],
               "u_min": [-1.0, -1.0], "u_max": [1.0, 1.0]},
    "robot-arm": {"type": "robot-arm", "load": "strings", "pot_noise": 0.0},
}


def _plant_of(kind):
    table = _CONFORMANCE_TABLES.get(kind)
    if table is None:
        pytest.skip(f"no conformance fixture for plant type {kind!r}")
    cfg = parse_config({"steps": 10, "plant": dict(table),
                        "reference": {"type": "reachable-steps", "hold": 5}})
    return cfg.plant


@pytest.mark.parametrize("kind", sorted(set(PLANTS) | set(_CONFORMANCE_TABLES)))
def test_plant_conformance(kind):
    """Every plant: shapes, purity of ``step``, clipping to the limits, steady state."""
    assert kind in PLANTS
    plant = _plant_of(kind)
    p, m = plant.p, plant.m
    assert plant.kind == kind
    assert plant.u_min.shape == (m,) and plant.u_max.shape == (m,)
    assert np.all(plant.u_min < plant.u_max)
    rest = plant.rest_input()
    assert rest.shape == (m,) and np.all((rest >= plant.u_min) & (rest <= plant.u_max))
    s0 = plant.initial_state()
    y0 = plant.output(s0)
    assert y0.shape == (p,) and np.all(np.isfinite(y0))
    # the initial state is at rest under the rest input
    # readings are exact up to the sensor's quantisation (half a step, the arm's 12-bit pots)
    q = 0.5 * plant.output_resolution + 1e-9
    assert np.all(np.abs(y0 - plant.steady_state(rest)) <= q)
    rng = np.random.default_rng(0)
    state = s0
    for _ in range(20):
        u = rng.uniform(plant.u_min, plant.u_max)
        before = plant.output(state)
        nxt = plant.step(state, u)
        # pure: stepping does not change the state it was given
        np.testing.assert_array_equal(plant.output(state), before)
        y = plant.output(nxt)
        assert y.shape == (p,) and np.all(np.isfinite(y))
        state = nxt
    # inputs outside the limits act as if clipped
    wild = plant.u_max + 3.0 * (plant.u_max - plant.u_min)
    wild[0] = plant.u_min[0] - 5.0
    np.testing.assert_allclose(plant.output(plant.step(state, wild)),
                               plant.output(plant.step(state, plant.clip(wild))), rtol=1e-12)
    np.testing.assert_array_equal(plant.clip(wild)[0], plant.u_min[0])
    # steady state: shape, and a long constant input reaches it
    u = 0.5 * (plant.u_min + plant.u_max)
    ss = plant.steady_state(u)
    assert ss.shape == (p,)
    for _ in range(500):
        state = plant.step(state, u)
    assert np.all(np.abs(plant.output(state) - ss) <= 0.5 * plant.output_resolution
                  + 1e-7 * (1 + np.abs(ss)))
    levels = plant.reachable_levels(np.random.default_rng(1), 3)
    assert levels.shape == (3, p) and np.all(np.isfinite(levels))
    assert len(plant.output_names_or_default()) == p
    assert len(plant.input_names_or_default()) == m
