"""Configuration of the robot arm (``[plant] type = "robot-arm"``) and its references
(``[reference] type = "workspace-steps"``).

Plant keys (all optional)::

    load = "none" | "strings"          the elastic-string load of Section 6.1
    string_stiffness_scale = 1.0       multiplies the documented string stiffnesses
    dt = 0.1                           sample time (s), see RobotArm; 1e-6 .. 10
    substeps = 8                       RK4 steps per sample
    q1_limit_deg = 60, q2_limit_deg = 180
    any other field of :class:`~umodel.plants.robot_arm.ArmParams` by its name
    (l1, l2, m1, m2, m_elbow, m_tip, jr1, jr2, km1, km2, r1, r2, v_supply, b1, b2, fc1,
    fc2, coulomb_velocity, gravity, string_k1, string_k2, string_r1, string_r2,
    string_d0, adc_bits, pot_range1, pot_range2, pot_noise, sensor_seed)

Reference keys::

    hold_s = 4.0            seconds each target is held (the paper's 4 s); at most
                            MAX_STEPS sample times
    margin_deg = 5.0        random targets keep this far inside the joint limits
    targets = [[x, y], ...] optional explicit tip targets (m), cycled; else random
    elbow = "nearest"       "nearest" (to the previous set point), "up" (+1) or "down" (-1)
"""

from __future__ import annotations

import math
from dataclasses import fields

import numpy as np

from ..errors import ConfigError, ParameterError, UnreachableError
from ..plants.kinematics import inverse, random_targets
from ..plants.robot_arm import ARM_DEFAULTS, ArmParams, RobotArm
from ..signals.references import hold_levels
from .run import MAX_STEPS, REFERENCE_MAKERS, register_plant, register_reference
from .schema import MAX_INT, Table, get_float, get_int, get_matrix, get_str

__all__ = ["arm_plant", "workspace_reference", "workspace_targets"]

_INT_FIELDS = {"adc_bits": (2, 24), "sensor_seed": (0, MAX_INT)}
#: sample times of the arm (s): a 1 MHz loop to one sample per 10 s
DT_RANGE = (1e-6, 10.0)
#: largest ``string_stiffness_scale`` (strings a million times the documented ones)
MAX_STRING_SCALE = 1e6
_ELBOWS = {"nearest": None, "up": 1, "down": -1}


@register_plant("robot-arm")
def arm_plant(t: Table) -> RobotArm:
    """Build the arm from its ``[plant]`` table (keys in the module doc)."""
    load = get_str(t, "load", default="none", choices=["none", "strings"])
    scale = get_float(t, "string_stiffness_scale", default=1.0, min_value=0.0,
                      max_value=MAX_STRING_SCALE)
    dt = get_float(t, "dt", default=0.1, min_value=DT_RANGE[0], max_value=DT_RANGE[1])
    substeps = get_int(t, "substeps", default=8, min_value=1, max_value=1000)
    over = {}
    for f in fields(ArmParams):
        name = f.name
        if name in ("q1_limit", "q2_limit"):
            key = name + "_deg"
            if key in t:
                over[name] = math.radians(get_float(t, key))
            t.raw(key, None)
            continue
        if name not in t:
            t.raw(name, None)
            continue
        if name in _INT_FIELDS:
            lo, hi = _INT_FIELDS[name]
            over[name] = get_int(t, name, min_value=lo, max_value=hi)
        else:
            over[name] = get_float(t, name)
    params = ArmParams(**{**{f.name: getattr(ARM_DEFAULTS, f.name) for f in fields(ArmParams)},
                          **over})
    t.finish()
    try:
        return RobotArm(params=params, load=load, string_stiffness_scale=scale, dt=dt,
                        substeps=substeps)
    except ParameterError as exc:
        raise ConfigError(arm_key(exc.name, t.path), exc.detail) from None


def arm_key(name: str, table: str = "plant") -> str:
    """The key of a parameter of the arm (``ArmParams.q1_limit`` -> ``plant.q1_limit_deg``,
    ``RobotArm.dt`` -> ``plant.dt``)."""
    field = name.partition(".")[2]
    return f"{table}.{field}_deg" if field in ("q1_limit", "q2_limit") else f"{table}.{field}"


@register_reference("workspace-steps")
def workspace_reference(t: Table, plant) -> dict:
    """Check a ``workspace-steps`` table; explicit targets are solved here, so a bad one
    fails at load time with its key."""
    if not isinstance(plant, RobotArm):
        raise ConfigError(t.key("type"), f"'workspace-steps' is for plant type 'robot-arm', "
                                         f"not {plant.kind!r}")
    hold_s = get_float(t, "hold_s", default=4.0, min_value=0.0, strict_min=True)
    if hold_s < plant.dt:
        raise ConfigError(t.key("hold_s"), f"expected at least one sample time "
                                           f"({plant.dt:g} s), got {hold_s:g}")
    if hold_s / plant.dt > MAX_STEPS:
        raise ConfigError(t.key("hold_s"), f"expected at most {MAX_STEPS} sample times "
                                           f"({MAX_STEPS * plant.dt:g} s), got {hold_s:g}")
    margin = math.radians(get_float(t, "margin_deg", default=5.0, min_value=0.0))
    lim = plant.geometry.limits
    if margin >= lim.min():
        raise ConfigError(t.key("margin_deg"), f"must be below the smallest joint limit "
                                               f"({math.degrees(lim.min()):.1f} deg)")
    elbow = _ELBOWS[get_str(t, "elbow", default="nearest", choices=list(_ELBOWS))]
    targets = get_matrix(t, "targets", shape=(None, 2), default=None)
    joints = None
    if targets is not None:
        joints = np.zeros_like(targets)
        prev = np.zeros(2)
        for i, (x, y) in enumerate(targets):
            try:
                joints[i] = inverse(x, y, plant.geometry, elbow=elbow, near=prev)
            except UnreachableError as exc:
                raise ConfigError(f"{t.key('targets')}[{i}]", str(exc))
            prev = joints[i]
    t.finish({"type", "hold_s", "margin_deg", "elbow", "targets"})
    return {"hold_s": hold_s, "margin": margin, "elbow": elbow, "targets": targets,
            "joints": joints}


def workspace_targets(spec: dict, plant: RobotArm, n: int, rng: np.random.Generator):
    """Tip targets (k, 2) and joint set points (k, 2) of a ``workspace-steps`` spec."""
    hold = max(1, int(round(spec["hold_s"] / plant.dt)))
    k = -(-n // hold)
    if spec.get("joints") is not None:
        idx = np.arange(k) % len(spec["joints"])
        return spec["targets"][idx], spec["joints"][idx]
    return random_targets(k, rng, plant.geometry, margin=spec["margin"],
                          elbow=spec.get("elbow"))


def _make(spec: dict, plant: RobotArm, n: int, rng: np.random.Generator) -> np.ndarray:
    hold = max(1, int(round(spec["hold_s"] / plant.dt)))
    _, joints = workspace_targets(spec, plant, n, rng)
    return hold_levels(joints, hold, n)


REFERENCE_MAKERS["workspace-steps"] = _make
