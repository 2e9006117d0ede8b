"""The dead-time plants of benchmarks/dead_time_plants.py (docs/results-literature.md,
"Plants with dead time"), as a run file names them: each input first moves each output
after the dead time of its model, and settles at the model's static gain."""

from __future__ import annotations

import numpy as np

from conftest import REPO
from umodel.config import parse_config

BENCH = REPO / "benchmarks"


def _plant(factory, p):
    data = {"steps": 10, "plant": {"type": "python", "factory": f"dead_time_plants:{factory}"},
            "reference": {"type": "steps", "levels": [[0.0] * p], "hold": 5}}
    return parse_config(data, base_dir=BENCH).plant


def _first_move(plant, u, steps=60):
    """Per output, the first sample t whose output moved after u held from t = 0."""
    s, ys = plant.initial_state(), []
    for _ in range(steps):
        ys.append(plant.output(s))
        s = plant.step(s, np.asarray(u, float))
    moved = np.abs(np.array(ys)) > 0
    return [int(np.argmax(moved[:, i])) for i in range(plant.p)]


def test_the_hammerstein_plant_answers_after_its_dead_time_at_its_static_gain():
    plant = _plant("make_hammerstein_dead_time", 1)
    # y(t+1) = ... + 0.15 x(t-2) + ...: u(0) first shows in y(3)
    assert _first_move(plant, [1.0]) == [3]
    # static gain (0.15 + 0.05) / (1 - 1.2 + 0.4) = 1 from x = u + u^2/2 - u^3/10
    np.testing.assert_allclose(plant.steady_state(np.array([1.0])), [1.4], rtol=1e-6)


def test_the_wood_berry_column_has_its_dead_times_and_gains():
    plant = _plant("make_wood_berry", 2)
    # Wood and Berry (1973): R reaches xD after 1 min and xB after 7; S both after 3
    # (sampled at 1 min, plus the sample of the hold: y(D + 1))
    assert _first_move(plant, [0.1, 0.0]) == [2, 8]
    assert _first_move(plant, [0.0, 0.1]) == [4, 4]
    # steady state: the gain matrix times the valve's flow 1.2 tanh(u / 1.2)
    u = np.array([0.5, -0.3])
    v = 1.2 * np.tanh(u / 1.2)
    np.testing.assert_allclose(plant.steady_state(u),
                               np.array([[12.8, -18.9], [6.6, -19.4]]) @ v, rtol=1e-5)
