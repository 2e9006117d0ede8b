"""Kinematics of the two-link arm (paper Eq. 39-43, ERRATA item 9)."""

import math

import numpy as np
import pytest

from umodel.errors import UnreachableError
from umodel.plants.kinematics import (ArmGeometry, JointLimitError, forward, inverse,
                                      inverse_all, random_targets)

G = ArmGeometry()


def test_known_points():
    # stretched out along x (Eq. 42-43 at q = 0)
    np.testing.assert_allclose(forward([0.0, 0.0]), [0.49, 0.0], atol=1e-15)
    # elbow at a right angle: tip at (L1, L2)
    np.testing.assert_allclose(forward([0.0, math.pi / 2]), [0.30, 0.19], atol=1e-15)
    q = inverse(0.30, 0.19, G, elbow=-1)
    np.testing.assert_allclose(q, [0.0, math.pi / 2], atol=1e-12)


def test_round_trip_both_elbows():
    rng = np.random.default_rng(0)
    lo, hi = G.reach
    n = 0
    while n < 300:
        x, y = rng.uniform(-hi, hi, 2)
        if not lo + 1e-6 < math.hypot(x, y) < hi - 1e-6:
            continue
        n += 1
        for q in inverse_all(x, y, G):
            np.testing.assert_allclose(forward(q, G), [x, y], atol=1e-12)


def test_fk_then_ik_recovers_angles_inside_limits():
    rng = np.random.default_rng(1)
    for _ in range(300):
        q = np.array([rng.uniform(-G.q1_limit, G.q1_limit), rng.uniform(-3.1, 3.1)])
        if abs(q[1]) < 1e-3:
            continue
        x, y = forward(q, G)
        elbow = 1 if q[1] < 0 else -1
        np.testing.assert_allclose(inverse(x, y, G, elbow=elbow), q, atol=1e-9)


def test_eq41_as_printed_fails_the_round_trip():
    # ERRATA item 9: theta2 = gamma (Eq. 41 as printed) does not satisfy Eq. 42-43
    x, y = 0.25, 0.2
    l1, l2 = G.l1, G.l2
    b = math.hypot(x, y)
    t1 = math.atan2(y, x) + math.acos((l1 ** 2 - l2 ** 2 + b ** 2) / (2 * l1 * b))
    gamma = math.acos((l1 ** 2 + l2 ** 2 - b ** 2) / (2 * l1 * l2))
    assert np.linalg.norm(forward([t1, gamma]) - [x, y]) > 0.05
    np.testing.assert_allclose(forward([t1, -(math.pi - gamma)]), [x, y], atol=1e-12)


def test_unreachable_targets_raise():
    with pytest.raises(UnreachableError, match="outside the workspace"):
        inverse(0.6, 0.0, G)
    with pytest.raises(UnreachableError, match="outside the workspace"):
        inverse(0.05, 0.0, G)     # inside the inner radius |L1 - L2| = 0.11 m


def test_joint_limits_are_respected():
    # behind the base: needs |theta1| > 60 deg with either elbow
    with pytest.raises(JointLimitError, match="joint angles outside the limits"):
        inverse(-0.3, 0.0, G)
    # one elbow inside, the other outside: asking for the bad one fails
    x, y = forward([math.radians(-55), -1.0], G)
    assert G.within_limits(inverse(x, y, G, elbow=1))
    with pytest.raises(JointLimitError):
        inverse(x, y, G, elbow=-1)


def test_random_targets_inside_workspace_and_limits():
    rng = np.random.default_rng(3)
    margin = math.radians(5)
    tips, joints = random_targets(50, rng, G, margin=margin)
    assert tips.shape == joints.shape == (50, 2)
    np.testing.assert_allclose(forward(joints, G), tips, atol=1e-12)
    assert np.all(np.abs(joints) <= G.limits - margin + 1e-12)
    r = np.hypot(tips[:, 0], tips[:, 1])
    assert np.all((r > G.reach[0]) & (r < G.reach[1]))
