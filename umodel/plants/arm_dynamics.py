"""Dynamics of the paper's 2-DoF robot arm (Section 6.1) as pure functions of the state,
the input and the constants of :class:`~umodel.plants.arm_params.ArmParams`.

Equations of motion of the planar two-link manipulator, ``q = (theta1, theta2)`` with
``theta2`` relative to the primary link (see :mod:`umodel.plants.kinematics`)::

    M(q) q'' + C(q, q') q' + g(q) + F(q') + tau_load(q) = tau                     (1)

* ``M, C``: rigid links with distributed mass, a lumped elbow mass (the secondary motor,
  its bracket and potentiometer) and a tip mass, plus the gear-reflected rotor inertia of
  each motor on the diagonal of ``M``. With ``m_a = M2 L1 l2c``::

      M11 = I1 + I2 + M1 l1c^2 + M2 (L1^2 + l2c^2 + 2 L1 l2c cos q2) + Jr1
      M12 = I2 + M2 (l2c^2 + L1 l2c cos q2),   M22 = I2 + M2 l2c^2 + Jr2
      C q' = m_a sin(q2) [ -q2' (2 q1' + q2'),  q1'^2 ]

* ``g(q)``: gravity ``gravity`` (m/s^2) along ``-y``; the default 0 is a horizontal
  table-top arm (the paper's elastic strings, not gravity, are the load).
* ``F(q') = b q' + Fc tanh(q' / w_c)``: gear viscous and (smoothed) Coulomb friction.
* ``tau_load``: per joint, an elastic string on each side wound on a pulley of radius
  ``r`` at the joint, pre-stretched by ``d0``; the side ``s = +/-1`` is stretched by
  ``x_s = d0 + s r q`` and pulls with ``T_s = k max(0, x_s)`` (a string only pulls), so
  ``tau_load = r (T_+ - T_-)``: both taut near the centre, one slack beyond ``|q| > d0/r``,
  tension and torque rising with the angle. The secondary joint's strings are anchored
  on the primary link, so its load depends on ``theta2`` only.
* ``tau``: a DC gearmotor per joint, armature inductance neglected (electrical time
  constant << mechanical), torque and back-emf referred to the output shaft:
  ``tau = k_m (V - k_m q') / R`` with ``V = V_s u``, ``u`` the drive command
  (H-bridge duty, -1..1, saturating at the supply ``V_s``).

Hard stops (:func:`arm_rk4`): a joint that reaches its limit is held there (position
clamped, velocity into the stop set to zero: an inelastic stop) until the net torque
pulls it away.

Integration: classical RK4 with ``n`` steps per sample, the input held (ZOH). The
kernels are plain Python that numba compiles, all of them when one is first looked up
on this module (cached in the user cache, :mod:`umodel._jitcache`); compiled closed
loops call them too.
"""

from __future__ import annotations

import math
import os
import threading

import numpy as np

from .._jitcache import install_kernel_locator, numba_cache
from .arm_params import ArmParams

__all__ = ["CONST_NAMES", "arm_constants", "arm_accel", "arm_rk4", "arm_energy",
           "string_torque", "hard_stop", "read_sensor", "fastest_rate"]


def _njit(fn):
    """``fn`` compiled by numba (cached in the user cache, :mod:`umodel._jitcache`), or
    ``fn`` itself without numba."""
    try:
        from numba import njit
    except ImportError:  # pragma: no cover - numba is a dependency
        return fn
    with numba_cache():
        return njit(cache=True, fastmath=False)(fn)


#: the kernels of this module, as plain Python, by name: each is compiled, all at once,
#: when one of them is first looked up on the module (:func:`__getattr__`), so that
#: importing the arm (``umodel --help``, a configuration's keys) does not import numba
_KERNELS: dict = {}


def _kernel(fn):
    _KERNELS[fn.__name__] = fn
    return fn


_COMPILING = threading.Lock()


def _compile_kernels() -> None:
    with _COMPILING:                 # two threads' first lookups bind one set
        if all(name in globals() for name in _KERNELS):
            return
        # the disk cache keys these kernels on this file's contents (umodel._jitcache)
        install_kernel_locator(os.path.dirname(os.path.abspath(__file__)),
                               ("arm_dynamics.py",))
        # bound as module globals, where the kernels' own calls of each other look them up
        made = {name: _njit(fn) for name, fn in _KERNELS.items()}
        globals().update(made)


def __getattr__(name):
    if name in _KERNELS:
        _compile_kernels()
        return globals()[name]
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")

#: layout of the constants vector handed to the kernels (:func:`arm_constants`)
CONST_NAMES = ("a11", "a11c", "a12", "a12c", "a22", "h", "g1", "g2", "kv1", "kv2", "be1",
               "be2", "b1", "b2", "fc1", "fc2", "wc", "k1", "k2", "r1", "r2", "d0", "lim1",
               "lim2")


def arm_constants(p: ArmParams, load: bool, motors: bool = True) -> dict:
    """The constants of Eq. (1) by name (:data:`CONST_NAMES`): inertia terms, gravity,
    motor gain and back-emf, friction, strings (zero without ``load``) and joint limits;
    ``motors=False`` disconnects the motors (no drive, no back-emf braking)."""
    M1, l1c, I1, M2, l2c, I2 = p.lumped()
    L1 = p.l1
    return dict(
        a11=I1 + I2 + M1 * l1c ** 2 + M2 * (L1 ** 2 + l2c ** 2) + p.jr1,
        a11c=2 * M2 * L1 * l2c, a12=I2 + M2 * l2c ** 2, a12c=M2 * L1 * l2c,
        a22=I2 + M2 * l2c ** 2 + p.jr2, h=M2 * L1 * l2c,
        g1=p.gravity * (M1 * l1c + M2 * L1), g2=p.gravity * M2 * l2c,
        kv1=p.km1 * p.v_supply / p.r1 if motors else 0.0,
        kv2=p.km2 * p.v_supply / p.r2 if motors else 0.0,
        be1=p.km1 ** 2 / p.r1 if motors else 0.0, be2=p.km2 ** 2 / p.r2 if motors else 0.0,
        b1=p.b1, b2=p.b2, fc1=p.fc1, fc2=p.fc2, wc=p.coulomb_velocity,
        k1=p.string_k1 if load else 0.0, k2=p.string_k2 if load else 0.0,
        r1=p.string_r1, r2=p.string_r2, d0=p.string_d0, lim1=p.q1_limit, lim2=p.q2_limit)


@_kernel
def string_torque(q, k, r, d0):
    """Torque (N m) the two strings of one joint resist ``q`` with: ``r (T_+ - T_-)``."""
    tp = k * max(0.0, d0 + r * q)
    tm = k * max(0.0, d0 - r * q)
    return r * (tp - tm)


@_kernel
def hard_stop(q, w, lim):
    """One joint's hard stops at ``+-lim`` (inelastic): ``q`` clamped, and any motion
    into the stop stopped; returns ``(q, w)``."""
    if q > lim:
        return lim, min(w, 0.0)
    if q < -lim:
        return -lim, max(w, 0.0)
    return q, w


@_kernel
def arm_accel(q1, q2, w1, w2, u1, u2, c):
    """``q''`` of Eq. (1) at drive commands ``u`` (the constants ``c`` in the order of
    :data:`CONST_NAMES`)."""
    c2 = np.cos(q2)
    s2 = np.sin(q2)
    m11 = c[0] + c[1] * c2
    m12 = c[2] + c[3] * c2
    m22 = c[4]
    hs = c[5] * s2
    tau1 = c[8] * u1 - c[10] * w1
    tau2 = c[9] * u2 - c[11] * w2
    rhs1 = tau1 + hs * w2 * (2.0 * w1 + w2)
    rhs2 = tau2 - hs * w1 * w1
    if c[6] != 0.0 or c[7] != 0.0:
        c12 = np.cos(q1 + q2)
        rhs1 -= c[6] * np.cos(q1) + c[7] * c12
        rhs2 -= c[7] * c12
    wc = c[16]
    rhs1 -= c[12] * w1 + c[14] * np.tanh(w1 / wc)
    rhs2 -= c[13] * w2 + c[15] * np.tanh(w2 / wc)
    if c[17] != 0.0:
        rhs1 -= string_torque(q1, c[17], c[19], c[21])
    if c[18] != 0.0:
        rhs2 -= string_torque(q2, c[18], c[20], c[21])
    det = m11 * m22 - m12 * m12
    return (m22 * rhs1 - m12 * rhs2) / det, (m11 * rhs2 - m12 * rhs1) / det


@_kernel
def arm_rk4(q1, q2, w1, w2, u1, u2, c, h, n):
    """``n`` classical RK4 steps of length ``h`` with ``u`` held; hard stops at the limits."""
    lim1 = c[22]
    lim2 = c[23]
    for _ in range(n):
        a1, b1 = arm_accel(q1, q2, w1, w2, u1, u2, c)
        v1, v2 = w1 + 0.5 * h * a1, w2 + 0.5 * h * b1
        a2, b2 = arm_accel(q1 + 0.5 * h * w1, q2 + 0.5 * h * w2, v1, v2, u1, u2, c)
        x1, x2 = w1 + 0.5 * h * a2, w2 + 0.5 * h * b2
        a3, b3 = arm_accel(q1 + 0.5 * h * v1, q2 + 0.5 * h * v2, x1, x2, u1, u2, c)
        z1, z2 = w1 + h * a3, w2 + h * b3
        a4, b4 = arm_accel(q1 + h * x1, q2 + h * x2, z1, z2, u1, u2, c)
        q1 = q1 + h / 6.0 * (w1 + 2.0 * v1 + 2.0 * x1 + z1)
        q2 = q2 + h / 6.0 * (w2 + 2.0 * v2 + 2.0 * x2 + z2)
        w1 = w1 + h / 6.0 * (a1 + 2.0 * a2 + 2.0 * a3 + a4)
        w2 = w2 + h / 6.0 * (b1 + 2.0 * b2 + 2.0 * b3 + b4)
        q1, w1 = hard_stop(q1, w1, lim1)
        q2, w2 = hard_stop(q2, w2, lim2)
    return q1, q2, w1, w2


@_kernel
def read_sensor(q, lo, lsb, top, noise):
    """A potentiometer reading (rad) of angle ``q`` with wiper ``noise``: quantised to
    ``lsb`` steps above ``lo``, codes clipped to ``0 .. top``."""
    code = np.floor((q + noise - lo) / lsb + 0.5)
    code = min(max(code, 0.0), top)
    return lo + code * lsb


def arm_energy(q, w, params: ArmParams, load: bool = True) -> float:
    """Kinetic + gravity + string potential energy (J) of the state ``(q, q')``."""
    c = arm_constants(params, load)
    q1, q2 = float(q[0]), float(q[1])
    w1, w2 = float(w[0]), float(w[1])
    c2 = math.cos(q2)
    m11 = c["a11"] + c["a11c"] * c2
    m12 = c["a12"] + c["a12c"] * c2
    kin = 0.5 * (m11 * w1 * w1 + 2 * m12 * w1 * w2 + c["a22"] * w2 * w2)
    pot = c["g1"] * math.sin(q1) + c["g2"] * math.sin(q1 + q2)
    for qq, k, r in ((q1, c["k1"], c["r1"]), (q2, c["k2"], c["r2"])):
        pot += 0.5 * k * (max(0.0, c["d0"] + r * qq) ** 2 + max(0.0, c["d0"] - r * qq) ** 2)
    return kin + pot




def fastest_rate(c: dict) -> float:
    """Upper estimate of the fastest rate (1/s) of the linearised dynamics of the
    constants ``c`` (:func:`arm_constants`): per joint, damping over the smallest
    diagonal inertia (over ``q2``) plus the strings' stiffness frequency."""
    # smallest diagonal inertia over q2 (cos q2 = -1 for joint 1)
    j1 = c["a11"] - c["a11c"] - (c["a12"] - c["a12c"]) ** 2 / c["a22"]
    j1 = max(j1, 1e-9)
    j2 = c["a22"] - (c["a12"] + c["a12c"]) ** 2 / max(c["a11"] + c["a11c"], 1e-12)
    j2 = max(j2, 1e-9)
    rates = []
    for j, b, be, fc, k, r in ((j1, c["b1"], c["be1"], c["fc1"], c["k1"], c["r1"]),
                               (j2, c["b2"], c["be2"], c["fc2"], c["k2"], c["r2"])):
        damp = (b + be + fc / c["wc"]) / j
        stiff = math.sqrt(2 * k * r * r / j)
        rates.append(damp + stiff)
    return max(rates)


# the kernels are looked up through __getattr__ until they are compiled
for _name in _KERNELS:
    del globals()[_name]
del _name
