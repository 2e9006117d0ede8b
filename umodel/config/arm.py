"""Configuration of the robot arm (``[plant] type = "robot-arm"``) and its references
(``[reference] type = "workspace-steps"``).

The plant keys are the fields of :class:`~umodel.plants.robot_arm.RobotArm` (``load``,
``string_stiffness_scale``, ``dt``, ``substeps``) and of
:class:`~umodel.plants.arm_params.ArmParams` by name (the joint limits in degrees:
``q1_limit_deg``, ``q2_limit_deg``), all optional: :data:`ARM_KEYS`, made from the
fields' declarations, so the arm's own checks, this reader and the docs' table agree. A
:class:`~umodel.errors.ParameterError` of the arm (``ArmParams.m1``) is reported on its
key (``plant.m1``). The reference keys are :data:`WORKSPACE_KEYS`.
"""

from __future__ import annotations

import math
from dataclasses import fields

import numpy as np

from ..errors import ConfigError, ParameterError, UnreachableError
from ..plants.kinematics import inverse, random_targets
from ..plants.robot_arm import ARM_DEFAULTS, ArmParams, RobotArm
from ..signals.references import hold_levels
from .keys import field_key, key, path_of, read
from .run import MAX_STEPS, REFERENCE_MAKERS, register_plant, register_reference
from .schema import Table, get_matrix

__all__ = ["arm_plant", "workspace_reference", "workspace_targets", "ARM_KEYS",
           "WORKSPACE_KEYS"]

_ELBOWS = {"nearest": None, "up": 1, "down": -1}
_LIMIT_DOC = {"q1_limit": "primary joint limit `|theta1|` (deg): +/-60, paper Section 6.1",
              "q2_limit": "secondary joint limit `|theta2|` (deg): +/-180, paper Section 6.1"}


def _param_key(name: str):
    if name in _LIMIT_DOC:
        return field_key(ArmParams, name, f"{name}_deg", checked=False, degrees=True,
                         doc=_LIMIT_DOC[name])
    # the arm checks its numbers (ArmParams.<field>, named for the key); the integers are
    # checked as they are read
    spec = next(f.metadata["param"] for f in fields(ArmParams) if f.name == name)
    return field_key(ArmParams, name, checked=spec.kind is int)


#: ``[plant] type = "robot-arm"``: the arm's options, then its physical parameters
ARM_KEYS = (*(field_key(RobotArm, n) for n in ("load", "string_stiffness_scale", "dt",
                                               "substeps")),
            *(_param_key(f.name) for f in fields(ArmParams)))

#: ``[reference] type = "workspace-steps"``
WORKSPACE_KEYS = (
    key("hold_s", 4.0, min=0.0, strict_min=True,
        doc="seconds each target is held (the paper's 4 s): at least one sample time, at "
            "most 1e6 sample times"),
    key("margin_deg", 5.0, min=0.0,
        doc="random targets keep this far (deg) inside the joint limits; below the "
            "smallest limit"),
    key("elbow", "nearest", choices=list(_ELBOWS),
        doc="the inverse kinematics' solution: `nearest` to the previous set point, `up` "
            "(+1) or `down` (-1)"),
    key("targets", None, kind=None, form="a matrix, one row `[x, y]` (m) per target",
        shown="random",
        doc="explicit tip targets, cycled; without them, random targets in the reachable "
            "workspace"),
)
_W = {k.name: k for k in WORKSPACE_KEYS}


@register_plant("robot-arm", ARM_KEYS)
def arm_plant(t: Table) -> RobotArm:
    """Build the arm from its ``[plant]`` table (:data:`ARM_KEYS`)."""
    options, over = {}, {}
    for k in ARM_KEYS:
        owner, _, name = k.sets.partition(".")
        if owner == "RobotArm":
            options[name] = read(t, k)
        elif k.name in t:
            over[name] = read(t, k)
        else:
            t.raw(k.name, None)                        # read: not an unknown key
    params = ArmParams(**{**{f.name: getattr(ARM_DEFAULTS, f.name) for f in fields(ArmParams)},
                          **over})
    t.finish()
    try:
        return RobotArm(params=params, **options)
    except ParameterError as exc:
        raise ConfigError(path_of(exc.name, ARM_KEYS, t.path), exc.detail) from None


@register_reference("workspace-steps", WORKSPACE_KEYS)
def workspace_reference(t: Table, plant) -> dict:
    """Check a ``workspace-steps`` table; explicit targets are solved here, so a bad one
    fails at load time with its key."""
    if not isinstance(plant, RobotArm):
        raise ConfigError(t.key("type"), f"'workspace-steps' is for plant type 'robot-arm', "
                                         f"not {plant.kind!r}")
    hold_s = read(t, _W["hold_s"])
    if hold_s < plant.dt:
        raise ConfigError(t.key("hold_s"), f"expected at least one sample time "
                                           f"({plant.dt:g} s), got {hold_s:g}")
    if hold_s / plant.dt > MAX_STEPS:
        raise ConfigError(t.key("hold_s"), f"expected at most {MAX_STEPS} sample times "
                                           f"({MAX_STEPS * plant.dt:g} s), got {hold_s:g}")
    margin = math.radians(read(t, _W["margin_deg"]))
    lim = plant.geometry.limits
    if margin >= lim.min():
        raise ConfigError(t.key("margin_deg"), f"must be below the smallest joint limit "
                                               f"({math.degrees(lim.min()):.1f} deg)")
    elbow = _ELBOWS[read(t, _W["elbow"])]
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
    t.finish({"type", *_W})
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
