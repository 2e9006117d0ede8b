"""The robot-arm plant: energy, equilibria, hard stops, sensor, configuration errors, PID."""

import math
from dataclasses import replace

import numpy as np
import pytest

from umodel.cli.main import main as cli_main
from umodel.config import build, parse_config
from umodel.control.pid import PIDController
from umodel.errors import ConfigError, ParameterError, UnreachableError
from umodel.plants.robot_arm import ARM_DEFAULTS, RobotArm, arm_energy
from umodel.tuning import PID_TUNERS
from umodel.tuning.arm import pid_arm_errors, pid_tuning_reference, tune_arm_pid
from umodel.simulation import simulate


def _lossless(**kw):
    p = replace(ARM_DEFAULTS, b1=0.0, b2=0.0, fc1=0.0, fc2=0.0, **kw)
    return p


def _run(arm, state, n, u=(0.0, 0.0)):
    states = [state]
    for _ in range(n):
        state = arm.step(state, np.asarray(u))
        states.append(state)
    return states


@pytest.mark.parametrize("gravity,load", [(0.0, "strings"), (9.81, "strings"),
                                          (9.81, "none")])
def test_energy_conserved_without_input_and_friction(gravity, load):
    params = _lossless(gravity=gravity)
    arm = RobotArm(params=params, load=load, motor_torque_off=True, dt=0.01, substeps=8)
    s0 = (0.3, -0.5, 3.0, -3.0, 0)           # moving, well inside the limits
    states = _run(arm, s0, 40)
    e = np.array([arm_energy(s[:2], s[2:4], arm.effective_params, load == "strings")
                  for s in states])
    q = np.array([s[:2] for s in states])
    assert np.all(np.abs(q[:, 0]) < params.q1_limit)    # no hard stop touched
    # RK4 at h = 1.25 ms: the local error is O(h^5), the drift over 0.4 s ~1e-8 relative
    # (one 0.1 s step per sample drifts by 3e-4: the check can fail)
    assert np.max(np.abs(e - e[0])) < 1e-6 * max(abs(e[0]), 1e-3)
    assert np.ptp(q[:, 1]) > 0.3                          # it really moved


def test_friction_and_back_emf_dissipate():
    arm = RobotArm(load="strings")
    states = _run(arm, (0.3, 1.0, 0.0, 0.0, 0), 100)
    e = np.array([arm_energy(s[:2], s[2:4], arm.effective_params) for s in states])
    e = e - arm_energy([0, 0], [0, 0], arm.effective_params)   # pre-stretch energy at rest
    assert e[-1] < 0.05 * e[0]
    assert np.all(np.diff(e) <= 1e-12)


def test_steady_state_matches_a_long_simulation():
    arm = RobotArm(load="strings")
    u = np.array([0.3, -0.2])
    q_ss = arm.steady_state(u)
    s = _run(arm, arm.initial_state(), 200, u)[-1]
    # Coulomb friction is smoothed (tanh), so at rest it vanishes: the simulation agrees
    np.testing.assert_allclose(arm.angles(s), q_ss, atol=1e-4)
    # at rest the motor's stall torque k V_s u / R balances the strings
    np.testing.assert_allclose(arm.string_torque(q_ss), arm.params.stall_torque() * u,
                               rtol=1e-9)


def test_no_equilibrium_without_load():
    with pytest.raises(UnreachableError):
        RobotArm().steady_state(np.array([0.2, 0.1]))


def test_string_torque_relative_to_stall():
    arm = RobotArm(load="strings")
    stall = arm.params.stall_torque()
    tau = arm.string_torque([math.radians(60), math.pi]) / stall
    # r k (d0 + r q): joint 1 0.05*220*(0.02+0.05*pi/3), joint 2 0.02*300*(0.02+0.02*pi)
    np.testing.assert_allclose(tau, [0.05 * 220 * (0.02 + 0.05 * math.pi / 3) / 2.0,
                                     0.02 * 300 * (0.02 + 0.02 * math.pi) / 1.0])
    assert np.all(tau > 0.35)
    # tension only pulls: beyond d0 / r one string is slack and the torque is linear in q
    assert np.isclose(RobotArm(load="strings", string_stiffness_scale=2).string_torque(
        [1.0, 0.0])[0], 2 * arm.string_torque([1.0, 0.0])[0])


def test_hard_stop_holds_the_joint():
    arm = RobotArm()
    states = _run(arm, arm.initial_state(), 60, (1.0, 0.0))
    q1 = np.array([s[0] for s in states])
    assert np.max(q1) <= arm.params.q1_limit + 1e-15
    assert np.isclose(q1[-1], arm.params.q1_limit)
    assert states[-1][2] == 0.0                   # no velocity into the stop
    back = _run(arm, states[-1], 20, (-1.0, 0.0))[-1]
    assert back[0] < arm.params.q1_limit - 0.1    # and it leaves the stop when driven back


def test_sensor_reading_is_quantised_and_close():
    arm = RobotArm()
    rng = np.random.default_rng(0)
    lsb = arm.output_resolution
    adc_lo = arm.kernel_args()[4]
    for k in range(200):
        q = rng.uniform(-1, 1, 2)
        y = arm.output((q[0], q[1], 0.0, 0.0, k))
        codes = (y - adc_lo) / lsb
        np.testing.assert_allclose(codes, np.round(codes), atol=1e-6)
        assert np.all(np.abs(y - q) < lsb / 2 + 5 * arm.params.pot_noise)


def _cfg(plant=None, reference=None, controller=None, steps=50):
    d = {"steps": steps, "plant": {"type": "robot-arm", **(plant or {})},
         "reference": {"type": "workspace-steps", **(reference or {})}}
    if controller:
        d["controller"] = controller
    return d


@pytest.mark.parametrize("plant,key", [({"m1": -0.1}, "plant.m1"), ({"l1": 0.0}, "plant.l1"),
                                       ({"dt": 0.5}, "plant.dt"), ({"load": "rope"}, "plant.load"),
                                       ({"string_stiffness_scale": -1}, "plant.string_stiffness_scale"),
                                       ({"mass": 1.0}, "plant.mass")])
def test_bad_plant_keys_name_the_key(plant, key):
    with pytest.raises(ConfigError) as exc:
        parse_config(_cfg(plant))
    assert exc.value.path == key


@pytest.mark.parametrize("plant,message", [
    ({"m1": -0.1}, "plant.m1: expected a number > 0, got -0.1"),
    ({"b1": 2e6}, "plant.b1: expected a number <= 1e+06, got 2000000.0"),
    ({"q1_limit_deg": 0.0}, "plant.q1_limit_deg: expected 0 < limit <= 180 deg"),
    ({"q2_limit_deg": 200.0}, "plant.q2_limit_deg: expected 0 < limit <= 180 deg"),
    ({"pot_range1": 1.0}, "plant.pot_range1: the potentiometer must cover the joint range"),
    ({"load": "strings", "string_k1": 1e6}, "plant.string_k1: sample time 0.1 s with 8 RK4"),
    ({"load": "strings", "string_stiffness_scale": 1e4},
     "plant.string_stiffness_scale: sample time 0.1 s"),
    ({"dt": 0.5}, "plant.dt: sample time 0.5 s with 8 RK4 substeps"),
])
def test_parameter_errors_of_the_arm_become_key_paths(plant, message):
    """The arm raises ParameterError("ArmParams.m1", ...); the configuration layer names
    the key of the run file (the degree keys for the joint limits)."""
    with pytest.raises(ConfigError) as exc:
        parse_config(_cfg(plant))
    assert str(exc.value).startswith(message), str(exc.value)


@pytest.mark.parametrize("kw,name", [
    (dict(params=replace(ARM_DEFAULTS, l1=0.0)), "ArmParams.l1"),
    (dict(params=replace(ARM_DEFAULTS, q1_limit=4.0)), "ArmParams.q1_limit"),
    (dict(load="rope"), "RobotArm.load"),
    (dict(dt=0.5), "RobotArm.dt"),
])
def test_python_callers_get_the_parameter_error(kw, name):
    with pytest.raises(ParameterError) as exc:
        RobotArm(**kw)
    assert exc.value.name == name and not isinstance(exc.value, ConfigError)


def test_bad_targets_name_the_key():
    with pytest.raises(ConfigError) as exc:
        parse_config(_cfg(reference={"targets": [[0.3, 0.1], [0.7, 0.0]]}))
    assert exc.value.path == "reference.targets[1]" and "outside the workspace" in str(exc.value)
    with pytest.raises(ConfigError) as exc:
        parse_config(_cfg(reference={"targets": [[-0.3, 0.0]]}))
    assert "joint angles outside the limits" in str(exc.value)
    with pytest.raises(ConfigError) as exc:
        parse_config({"steps": 5, "plant": {"type": "heat-exchanger"},
                      "reference": {"type": "workspace-steps"}})
    assert exc.value.path == "reference.type"


def test_cli_exit_status_2(tmp_path, capsys):
    f = tmp_path / "bad.toml"
    f.write_text('steps = 10\n[plant]\ntype = "robot-arm"\nm2 = -1.0\n'
                 '[reference]\ntype = "workspace-steps"\n')
    assert cli_main(["simulate", str(f)]) == 2
    assert "plant.m2" in capsys.readouterr().err


def test_workspace_reference_holds_and_solves():
    cfg = parse_config(_cfg(reference={"hold_s": 0.5}, controller={"type": "pid"}, steps=40))
    b = build(cfg)
    r = b.reference
    assert r.shape == (41, 2)
    assert np.all(r[:5] == r[0]) and not np.all(r[5] == r[4])    # 0.5 s = 5 samples
    assert np.all(np.abs(r) <= b.plant.geometry.limits)
    assert b.warmup == 5


def test_pid_kernel_equals_the_pid_controller():
    arm = RobotArm()
    gains = tune_arm_pid(arm)
    ref = pid_tuning_reference(arm)
    res = simulate(arm, PIDController(gains, arm.u_min, arm.u_max), ref, None, len(ref) - 1)
    err = pid_arm_errors(arm, np.r_[gains.kp, gains.ki, gains.kd], ref,
                         gains.derivative_filter)
    np.testing.assert_allclose(res.reference - res.output, err, atol=1e-12)


def test_tuned_pid_is_cached_and_settles_at_no_load():
    arm = RobotArm(load="strings")
    g1, g2 = PID_TUNERS["robot-arm"](arm), PID_TUNERS["robot-arm"](RobotArm())
    assert g1 is g2                                   # tuned on the no-load arm, cached
    from umodel.experiments.section6 import step_metrics
    ref = pid_tuning_reference(RobotArm())
    res = simulate(RobotArm(), PIDController(g1, arm.u_min, arm.u_max), ref, None,
                   len(ref) - 1)
    m = step_metrics(res.reference, res.output, res.dt, 1)
    assert max(m["overshoot_pct"]) < 20.0
    assert max(m["settling_time_s"]) < 1.5
