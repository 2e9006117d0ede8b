"""References and measurement noise (CONTRACT.md section 1, ERRATA items 3 and 11)."""

from __future__ import annotations

import numpy as np
import pytest

from umodel.config import build, parse_config
from umodel.plants import heat_exchanger
from umodel.signals import (hold_levels, noise_std, random_steps, reachable_steps, steps,
                            white_noise)


def test_noise_std_contract_definition():
    """``sigma_i = sqrt(mean_t r_i(t)^2 / 10^(S/10))``: power relative to the reference's
    mean square, not its variance (CONTRACT.md section 1)."""
    r = np.array([[1.0, 2.0], [3.0, 2.0]])
    # output 0: mean square (1 + 9)/2 = 5; output 1: 4 (a constant still has power)
    np.testing.assert_allclose(noise_std(r, 20.0), [np.sqrt(5 / 100), np.sqrt(4 / 100)],
                               rtol=1e-15)
    np.testing.assert_allclose(noise_std(r, 0.0), [np.sqrt(5.0), 2.0], rtol=1e-15)
    np.testing.assert_allclose(noise_std(r, 10.0), [np.sqrt(0.5), np.sqrt(0.4)], rtol=1e-15)


def test_white_noise_statistics_and_reproducibility():
    n = 40000
    r = np.column_stack([np.full(n, 2.0), np.where(np.arange(n) % 2, 1.0, -3.0)])
    v = white_noise(r, 20.0, np.random.default_rng(0))
    assert v.shape == r.shape
    want = noise_std(r, 20.0)
    # sample std of n Gaussian draws: relative standard error 1/sqrt(2n) ~ 0.35 %
    np.testing.assert_allclose(v.std(axis=0), want, rtol=0.02)
    np.testing.assert_allclose(v.mean(axis=0), 0.0, atol=4 * want.max() / np.sqrt(n))
    # measured SNR: 10 log10(mean r^2 / mean v^2) ~ 20 dB
    snr = 10 * np.log10(np.mean(r ** 2, axis=0) / np.mean(v ** 2, axis=0))
    np.testing.assert_allclose(snr, 20.0, atol=0.1)
    np.testing.assert_array_equal(v, white_noise(r, 20.0, np.random.default_rng(0)))
    np.testing.assert_array_equal(white_noise(r, None, np.random.default_rng(0)), 0.0)


def test_run_noise_follows_the_run_reference():
    """``build`` draws ``v(t)`` with the std of the run's own reference (ERRATA 3)."""
    cfg = parse_config({"steps": 4000, "seed": 3,
                        "plant": {"type": "heat-exchanger", "noise_snr_db": 10},
                        "reference": {"type": "steps", "levels": [[1.0, 0.5], [3.0, -1.0]],
                                      "hold": 100}})
    b = build(cfg)
    want = noise_std(b.reference[:4000], 10.0)
    np.testing.assert_allclose(want, [np.sqrt(5.0 / 10), np.sqrt(0.625 / 10)], rtol=1e-12)
    np.testing.assert_allclose(b.noise.std(axis=0), want, rtol=0.05)


def test_steps_hold_and_cycle():
    levels = [[1.0, 0.8], [2.0, 1.7]]
    r = steps(levels, 3, 10)
    expected = np.array([levels[0]] * 3 + [levels[1]] * 3 + [levels[0]] * 3 + [levels[1]])
    np.testing.assert_array_equal(r, expected)
    np.testing.assert_array_equal(hold_levels([[5.0]], 4, 3), [[5.0]] * 3)
    # one output: a flat list is one level per number, as `levels` in a run file
    np.testing.assert_array_equal(steps([0.3, 0.6], 2, 5), [[0.3], [0.3], [0.6], [0.6], [0.3]])


def test_random_steps_are_uniform_and_held():
    rng = np.random.default_rng(0)
    r = random_steps([0.0, -1.0], [1.0, 1.0], 5, 1000, rng)
    assert r.shape == (1000, 2)
    assert np.all(r >= [0.0, -1.0]) and np.all(r <= [1.0, 1.0])
    blocks = r.reshape(200, 5, 2)
    np.testing.assert_array_equal(blocks, np.repeat(blocks[:, :1], 5, axis=1))
    assert len(np.unique(blocks[:, 0, 0])) == 200
    # uniform on [0, 1]: mean 1/2, standard error 1/sqrt(12 * 200) ~ 0.02
    assert blocks[:, 0, 0].mean() == pytest.approx(0.5, abs=0.08)


def test_reachable_steps_are_steady_states_of_inputs_in_the_limits():
    """ERRATA 11: each level equals ``steady_state(u)`` for some ``u`` inside the limits."""
    plant = heat_exchanger()
    r = reachable_steps(plant, 10, 60, np.random.default_rng(4), margin=0.1)
    levels = r[::10]
    # re-draw the inputs with the same stream: the levels are their steady states
    rng = np.random.default_rng(4)
    for level in levels:
        u = rng.uniform(0.1, 0.9, size=2)
        np.testing.assert_allclose(level, plant.steady_state(u), rtol=1e-12)
    np.testing.assert_array_equal(r.reshape(6, 10, 2), np.repeat(r[::10][:, None], 10, 1))


def test_reachable_steps_without_a_steady_state_is_a_domain_error():
    """The library says why (UnreachableError); a run file's build names the key."""
    from umodel.config.run import make_reference
    from umodel.errors import ConfigError, UnreachableError
    from umodel.plants.robot_arm import RobotArm
    arm = RobotArm()                 # no load, no gravity: no equilibrium off the centre
    with pytest.raises(UnreachableError) as exc:
        reachable_steps(arm, 5, 20, np.random.default_rng(0))
    assert not isinstance(exc.value, ConfigError)
    assert str(exc.value).startswith("'reachable-steps' needs a plant with a steady state")
    spec = {"type": "reachable-steps", "hold": 5, "margin": 0.1}
    with pytest.raises(ConfigError) as exc:
        make_reference(spec, arm, 20, np.random.default_rng(0))
    assert exc.value.path == "reference.type"
    assert "needs a plant with a steady state: robot-arm: without load" in str(exc.value)
