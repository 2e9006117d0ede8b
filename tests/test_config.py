"""Run configurations (CONTRACT.md section 1): checking at the edge, defaults, build().

The error matrix of section 3 as seen from the command line is in ``test_cli.py``; here
the in-process API: :func:`parse_config`, :func:`load_config`, :func:`build`.
"""

from __future__ import annotations

import copy

import numpy as np
import pytest

from umodel.config import PLANTS, REFERENCES, build, load_config, parse_config
from umodel.control import UModelIMC
from umodel.control.pid import PIDController
from umodel.errors import ConfigError
from umodel.plants import HEAT_EXCHANGER_LIMITS, HammersteinPlant, UModelPlant

UMODEL_PLANT = {"type": "umodel", "c0": [0.2, -0.1], "a": [[[0.5, 0.1], [0.0, 0.4]]],
                "coefficients": [[[1.0, 0.3], [0.2, 0.8]], [[0.3, 0.0], [0.0, -0.2]]],
                "u_min": [-1.0, -1.0], "u_max": [1.0, 1.0]}
HAMMERSTEIN = {"type": "hammerstein", "poly": [[0.0, 1.0, 0.2], [0.1, 0.5, -0.1]],
               "a": [[[0.4, 0.0], [0.1, 0.3]]], "b": [[[1.0, 0.2], [0.0, 0.8]]],
               "u_min": [-1.0, 0.0], "u_max": [1.0, 2.0]}


def _cfg(plant=None, reference=None, **top):
    data = {"steps": 50, "plant": copy.deepcopy(plant or UMODEL_PLANT),
            "reference": reference or {"type": "reachable-steps", "hold": 10}}
    data.update(top)
    return data


def test_registries_hold_the_contract_types():
    assert {"heat-exchanger", "hammerstein", "umodel"} <= set(PLANTS)
    assert {"steps", "random-steps", "reachable-steps"} <= set(REFERENCES)


def test_defaults():
    cfg = parse_config(_cfg())
    assert cfg.steps == 50 and cfg.seed == 0 and cfg.noise_snr_db is None
    assert cfg.controller is None and cfg.warmup is None
    assert isinstance(cfg.plant, UModelPlant)
    b = build(cfg)
    assert b.warmup == 10                                # default: one hold
    assert b.reference.shape == (51, 2)                  # r(0..steps)
    np.testing.assert_array_equal(b.noise, 0.0)
    assert isinstance(b.controller, UModelIMC)
    np.testing.assert_array_equal(b.true_theta, cfg.plant.true_theta())


def test_heat_exchanger_default_limits():
    cfg = parse_config(_cfg({"type": "heat-exchanger"}))
    np.testing.assert_array_equal(cfg.plant.u_min, [HEAT_EXCHANGER_LIMITS[0]] * 2)
    np.testing.assert_array_equal(cfg.plant.u_max, [HEAT_EXCHANGER_LIMITS[1]] * 2)
    cfg = parse_config(_cfg({"type": "heat-exchanger", "u_min": [0.1, 0.2],
                             "u_max": [0.9, 0.8], "cubic": -24.201}))
    np.testing.assert_array_equal(cfg.plant.u_max, [0.9, 0.8])
    assert cfg.plant.poly[0, 3] == -24.201


def test_hammerstein_plant_from_table():
    cfg = parse_config(_cfg(HAMMERSTEIN))
    plant = cfg.plant
    assert isinstance(plant, HammersteinPlant) and (plant.p, plant.m) == (2, 2)
    np.testing.assert_array_equal(plant.poly, HAMMERSTEIN["poly"])
    np.testing.assert_array_equal(plant.b[0], HAMMERSTEIN["b"][0])
    assert build(cfg).true_theta is None              # not a U-model plant


def test_hammerstein_polynomials_of_their_own_degrees():
    """``poly``: one list per input (CONTRACT section 1), each of its own length; the
    shorter ones are zero-padded, so the plant is the same as with the zeros written."""
    ragged = dict(HAMMERSTEIN, poly=[[0.0, 1.0, 0.2], [0.1, 0.5, -0.1, 0.0, 0.05]])
    padded = dict(HAMMERSTEIN, poly=[[0.0, 1.0, 0.2, 0.0, 0.0], [0.1, 0.5, -0.1, 0.0, 0.05]])
    a, b = parse_config(_cfg(ragged)).plant, parse_config(_cfg(padded)).plant
    np.testing.assert_array_equal(a.poly, padded["poly"])
    u = np.array([0.7, 1.3])
    np.testing.assert_array_equal(a.nonlinearity(u), b.nonlinearity(u))
    for poly, path in (([[0.0, 1.0], [0.5]], "plant.poly[1]"),
                       ([[0.0, 1.0]], "plant.poly")):
        with pytest.raises(ConfigError) as exc:
            parse_config(_cfg(dict(HAMMERSTEIN, poly=poly)))
        assert exc.value.path == path


def test_reference_tables():
    cfg = parse_config(_cfg(reference={"type": "steps", "levels": [[1.0, 0.5], [0.2, 0.1]],
                                       "hold": 7}, seed=2))
    b = build(cfg)
    np.testing.assert_array_equal(b.reference[:7], [[1.0, 0.5]] * 7)
    np.testing.assert_array_equal(b.reference[7:14], [[0.2, 0.1]] * 7)
    cfg = parse_config(_cfg(reference={"type": "random-steps", "low": [0.0, 0.0],
                                       "high": [0.5, 0.4], "hold": 5}))
    r = build(cfg).reference
    assert np.all((r >= 0.0) & (r <= [0.5, 0.4]))


def test_a_single_output_s_levels_may_be_a_list_of_numbers():
    """For one output, levels = [a, b] is levels = [[a], [b]]; for two outputs a flat list
    is still refused, on the key."""
    siso = dict(HAMMERSTEIN, poly=[[0.0, 1.0]], a=[[[0.5]]], b=[[[0.5]]], u_min=[0.0],
                u_max=[2.0])
    flat = build(parse_config(_cfg(siso, {"type": "steps", "levels": [0.5, 1.0],
                                          "hold": 5}))).reference
    rows = build(parse_config(_cfg(siso, {"type": "steps", "levels": [[0.5], [1.0]],
                                          "hold": 5}))).reference
    np.testing.assert_array_equal(flat, rows)
    with pytest.raises(ConfigError) as exc:
        parse_config(_cfg(reference={"type": "steps", "levels": [0.5, 1.0], "hold": 5}))
    assert exc.value.path.startswith("reference.levels")


def test_seed_determines_the_run_and_overrides_work():
    cfg = parse_config(_cfg(seed=4, plant=dict(UMODEL_PLANT, noise_snr_db=20)))
    b1, b2 = build(cfg), build(cfg)
    np.testing.assert_array_equal(b1.reference, b2.reference)
    np.testing.assert_array_equal(b1.noise, b2.noise)
    other = build(cfg.with_overrides(seed=5))
    assert not np.array_equal(other.noise, b1.noise)
    assert cfg.with_overrides(steps=80).steps == 80
    assert cfg.steps == 50                                # frozen: overrides copy


def test_controller_tables():
    cfg = parse_config(_cfg(controller={"type": "umodel-imc", "estimator": "rls",
                                        "learning_rate": 0.99, "degree": 2,
                                        "singular_remedy": "pinv"}))
    imc = cfg.controller["imc"]
    assert imc.estimator == "rls" and imc.learning_rate == 0.99 and imc.degree == 2
    assert imc.newton.remedy == "pinv"
    # same structure as the plant: the true parameters stay known to the analysis
    assert build(cfg).true_theta is not None
    cfg3 = parse_config(_cfg(controller={"degree": 3}))
    assert build(cfg3).true_theta is None              # M = 3 model for an M = 2 plant
    # a new estimator without learning_rate takes that estimator's default
    cfg_lms = parse_config(_cfg(controller={"estimator": "lms"}))
    assert cfg_lms.controller["imc"].learning_rate == 0.05
    pid = parse_config(_cfg(controller={"type": "pid", "kp": 0.5, "ki": 0.1, "kd": 0.0}))
    assert pid.controller["type"] == "pid"
    assert isinstance(build(pid).controller, PIDController)


def test_metrics_warmup():
    cfg = parse_config(_cfg(metrics={"warmup": 3}))
    assert cfg.warmup == 3 and build(cfg).warmup == 3


@pytest.mark.parametrize("data,path", [
    (lambda d: d.pop("steps"), "steps"),
    (lambda d: d["plant"].pop("type"), "plant.type"),
    (lambda d: d.update(extra=1), "extra"),
    (lambda d: d["plant"].update(colour="red"), "plant.colour"),
    (lambda d: d.update(steps=0), "steps"),
    (lambda d: d.update(seed=-1), "seed"),
    (lambda d: d["plant"].update(type="boiler"), "plant.type"),
    (lambda d: d["plant"].update(c0=[0.1, float("nan")]), "plant.c0[1]"),
    (lambda d: d["plant"].update(a=[[[1.0, 0.0], [0.0, 0.5]]]), "plant.a"),
    (lambda d: d["reference"].update(hold=0), "reference.hold"),
    # TOML tells 500 from 500.0: the contract's ints take no float, integral or not
    (lambda d: d.update(steps=500.0), "steps"),
    (lambda d: d.update(seed=1.0), "seed"),
    (lambda d: d["reference"].update(hold=100.0), "reference.hold"),
    (lambda d: d.update(controller={"degree": 3.0}), "controller.degree"),
    (lambda d: d.update(metrics={"warmup": 10.0}), "metrics.warmup"),
    (lambda d: d.update(controller={"estimator": "eq38", "excitation_steps": 0}),
     "controller.excitation_steps"),
])
def test_parse_config_errors_name_the_key(data, path):
    d = _cfg()
    data(d)
    with pytest.raises(ConfigError) as exc:
        parse_config(d)
    assert exc.value.path == path
    assert str(exc.value).startswith(path + ": ")


def test_load_config_errors(tmp_path):
    with pytest.raises(ConfigError, match="cannot read file"):
        load_config(tmp_path / "missing.toml")
    bad = tmp_path / "bad.toml"
    bad.write_text("steps = = 3\n")
    with pytest.raises(ConfigError, match="not valid TOML") as exc:
        load_config(bad)
    assert str(bad) in str(exc.value)


def test_example_configuration_loads():
    from conftest import REPO
    cfg = load_config(REPO / "examples" / "heat_exchanger.toml")
    assert cfg.plant.kind == "heat-exchanger" and cfg.noise_snr_db == 20


@pytest.mark.parametrize("reference,path", [
    ({"type": "steps", "levels": [[0.5, 0.5], [-0.4, 4.0]], "hold": 50},
     "reference.levels[1][1]"),
    ({"type": "random-steps", "low": [-1.2, -1.0], "high": [0.5, 1.0], "hold": 50},
     "reference.low[0]"),
])
def test_arm_set_points_past_the_hard_stops_are_rejected(reference, path):
    """The joints end at +/-60 and +/-180 degrees (ERRATA 9): a set point past them
    cannot be reached, so it is a configuration error, not a silently saturated run."""
    with pytest.raises(ConfigError) as exc:
        parse_config({"steps": 100, "plant": {"type": "robot-arm"}, "reference": reference})
    assert exc.value.path == path and "hard stops" in str(exc.value)
    ok = dict(reference, levels=[[0.5, 0.5], [-0.4, 3.0]]) if "levels" in reference \
        else dict(reference, low=[-1.0, -1.0])
    parse_config({"steps": 100, "plant": {"type": "robot-arm"}, "reference": ok})
