"""Kinematics of the planar two-link arm (paper Section 6.1, Eq. 39-43, ERRATA item 9).

Angles: ``theta1`` of the primary link from the ``x`` axis, ``theta2`` of the secondary
link *relative* to the primary one (``theta2 = 0``: arm stretched out). Forward
kinematics (Eq. 42-43)::

    x = L1 cos(theta1) + L2 cos(theta1 + theta2)
    y = L1 sin(theta1) + L2 sin(theta1 + theta2)

Inverse kinematics (Eq. 39-41 with the correction of ERRATA item 9)::

    B      = sqrt(x^2 + y^2)                                         (Eq. 39)
    alpha  = acos((L1^2 - L2^2 + B^2) / (2 L1 B))
    gamma  = acos((L1^2 + L2^2 - B^2) / (2 L1 L2))     interior elbow angle (Eq. 41)
    elbow = +1:  theta1 = atan2(y, x) + alpha,  theta2 = -(pi - gamma)   (Eq. 40, "+")
    elbow = -1:  theta1 = atan2(y, x) - alpha,  theta2 = +(pi - gamma)

Eq. 41 as printed returns ``gamma``, the interior angle of the triangle, not the joint
angle; with Eq. 40's ``+`` sign only ``theta2 = -(pi - gamma)`` satisfies Eq. 42-43.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..errors import UnreachableError
from ..params import MAX_PHYSICAL, param

__all__ = ["ArmGeometry", "forward", "inverse", "inverse_all", "random_targets",
           "JointLimitError"]


class JointLimitError(UnreachableError):
    """A target is inside the annulus of reach but every elbow solution breaks a joint limit."""


@dataclass(frozen=True)
class ArmGeometry:
    """Link lengths and joint limits of the two-link arm (paper Section 6.1)."""

    l1: float = param(0.30, doc="primary link length (m), paper Section 6.1", min=0,
                      strict_min=True, max=MAX_PHYSICAL)
    l2: float = param(0.19, doc="secondary link length (m), paper Section 6.1", min=0,
                      strict_min=True, max=MAX_PHYSICAL)
    q1_limit: float = param(math.radians(60.0), doc="primary joint limit "
                            "`|theta1| <= q1_limit` (rad): +/-60 deg, paper Section 6.1",
                            min=0, strict_min=True, max=math.pi)
    q2_limit: float = param(math.pi, doc="secondary joint limit `|theta2| <= q2_limit` "
                            "(rad): +/-180 deg, paper Section 6.1", min=0, strict_min=True,
                            max=math.pi)

    @property
    def reach(self) -> tuple[float, float]:
        """Inner and outer radius of the annulus the tip can reach (ignoring joint limits)."""
        return abs(self.l1 - self.l2), self.l1 + self.l2

    @property
    def limits(self) -> np.ndarray:
        return np.array([self.q1_limit, self.q2_limit])

    def within_limits(self, q, margin: float = 0.0) -> bool:
        q = np.asarray(q, float)
        return bool(np.all(np.abs(q) <= self.limits - margin + 1e-12))


def forward(q, geometry: ArmGeometry = ArmGeometry()) -> np.ndarray:
    """Tip position ``(x, y)`` (m) of joint angles ``q`` (Eq. 42-43); ``q`` may be (..., 2)."""
    q = np.asarray(q, float)
    t1, t12 = q[..., 0], q[..., 0] + q[..., 1]
    x = geometry.l1 * np.cos(t1) + geometry.l2 * np.cos(t12)
    y = geometry.l1 * np.sin(t1) + geometry.l2 * np.sin(t12)
    return np.stack([x, y], axis=-1)


def inverse_all(x: float, y: float, geometry: ArmGeometry = ArmGeometry()) -> list[np.ndarray]:
    """Both elbow solutions ``[elbow +1, elbow -1]`` of the inverse kinematics (no limits).

    Raises
    ------
    UnreachableError
        If ``(x, y)`` lies outside the annulus ``|L1 - L2| <= B <= L1 + L2``.
    """
    l1, l2 = geometry.l1, geometry.l2
    b = math.hypot(x, y)                                                   # Eq. 39
    lo, hi = geometry.reach
    tol = 1e-12 * hi
    if not (math.isfinite(b) and lo - tol <= b <= hi + tol) or b == 0.0:
        raise UnreachableError(f"target ({x:.4g}, {y:.4g}) m is outside the workspace: "
                               f"distance {b:.4g} m from the base, reach is "
                               f"{lo:.4g} .. {hi:.4g} m")

    def _acos(c):
        return math.acos(min(1.0, max(-1.0, c)))

    alpha = _acos((l1 * l1 - l2 * l2 + b * b) / (2.0 * l1 * b))           # Eq. 40
    gamma = _acos((l1 * l1 + l2 * l2 - b * b) / (2.0 * l1 * l2))           # Eq. 41
    phi = math.atan2(y, x)
    return [np.array([phi + alpha, -(math.pi - gamma)]),                   # ERRATA item 9
            np.array([phi - alpha, math.pi - gamma])]


def inverse(x: float, y: float, geometry: ArmGeometry = ArmGeometry(), elbow: int | None = None,
            near=None, margin: float = 0.0) -> np.ndarray:
    """Joint angles that put the tip at ``(x, y)`` inside the joint limits.

    Parameters
    ----------
    x, y : float
        Target (m).
    elbow : {+1, -1, None}
        Which solution (see the module doc); ``None`` = whichever is inside the limits,
        the one nearest ``near`` if both are.
    near : (2,) array, optional
        Preferred configuration (e.g. the previous set point); default ``(0, 0)``.
    margin : float
        Keep this far (rad) inside each joint limit.

    Raises
    ------
    UnreachableError
        Outside the workspace annulus.
    JointLimitError
        Reachable only by breaking a joint limit (of the requested elbow, or of both).
    """
    sols = inverse_all(x, y, geometry)
    # wrap angles into (-pi, pi]; the secondary link may sit exactly at +/-pi
    sols = [np.array([_wrap(s[0]), _wrap(s[1])]) for s in sols]
    if elbow is not None:
        if elbow not in (1, -1):
            raise ValueError(f"elbow must be +1 or -1, got {elbow!r}")
        sols = [sols[0] if elbow == 1 else sols[1]]
    ok = [s for s in sols if geometry.within_limits(s, margin)]
    if not ok:
        lim = np.degrees(geometry.limits - margin)
        raise JointLimitError(
            f"target ({x:.4g}, {y:.4g}) m needs joint angles outside the limits "
            f"(|theta1| <= {lim[0]:.1f} deg, |theta2| <= {lim[1]:.1f} deg): "
            + ", ".join(f"({math.degrees(s[0]):.1f}, {math.degrees(s[1]):.1f}) deg"
                        for s in sols))
    ref = np.zeros(2) if near is None else np.asarray(near, float)
    return min(ok, key=lambda s: float(np.sum((s - ref) ** 2))).copy()


def _wrap(a: float) -> float:
    w = math.atan2(math.sin(a), math.cos(a))
    return math.pi if abs(w + math.pi) < 1e-12 else w


def random_targets(k: int, rng: np.random.Generator, geometry: ArmGeometry = ArmGeometry(),
                   margin: float = math.radians(5.0), radial_margin: float = 0.02,
                   start=None, elbow: int | None = None, max_tries: int = 100000):
    """``k`` tip targets uniform over the reachable workspace, and their joint set points.

    A target is drawn uniformly in the square around the base and kept if it lies in the
    annulus shrunk by ``radial_margin`` (m) and some elbow solution keeps ``margin`` (rad)
    inside the joint limits; of two such solutions the one nearest the previous set point
    is taken (starting from ``start``, default the central position), as a controller of
    a real arm would.

    Returns
    -------
    targets : (k, 2) array of tip positions (m)
    joints : (k, 2) array of joint set points (rad)
    """
    lo, hi = geometry.reach
    targets, joints = [], []
    prev = np.zeros(2) if start is None else np.asarray(start, float)
    tries = 0
    while len(targets) < k:
        tries += 1
        if tries > max_tries:
            raise UnreachableError("no reachable workspace target found: check the joint "
                                   "limits and margins")
        x, y = rng.uniform(-hi, hi, size=2)
        b = math.hypot(x, y)
        if not lo + radial_margin <= b <= hi - radial_margin:
            continue
        try:
            q = inverse(x, y, geometry, elbow=elbow, near=prev, margin=margin)
        except UnreachableError:
            continue
        targets.append((x, y))
        joints.append(q)
        prev = q
    return np.array(targets, float).reshape(-1, 2), np.array(joints, float).reshape(-1, 2)
