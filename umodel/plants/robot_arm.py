"""The paper's 2-DoF robot arm (Section 6.1) as a plant: dynamics, motors, strings, sensors.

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

Hard stops: a joint that reaches its limit is held there (position clamped, velocity into
the stop set to zero: an inelastic stop) until the net torque pulls it away.

Integration: classical RK4 with ``substeps`` steps per sample, the input held (ZOH).
Measurement: each angle is read by a potentiometer into a 12-bit ADC spanning the
potentiometer's electrical range, with wiper noise of standard deviation ``pot_noise``
(rad). The noise is a fixed pseudo-random sequence indexed by the sample number (seeded
by ``sensor_seed``), so ``output(state)`` stays a pure function of the state. The
plant's ``y°`` is this reading (its error to the true angle is below ~2 mrad);
:meth:`RobotArm.angles` gives the true angles.

Parameter sources (see :class:`ArmParams`): the link lengths and joint limits are the
paper's; the rest are the paper's silence filled with values of the kind of bench arm it
shows (aluminium bar links, 12 V metal gearmotors, 0-50 kOhm potentiometers), documented
field by field.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

import numpy as np

from .._jitcache import numba_cache
from ..errors import ParameterError, UnreachableError
from .base import Plant
from .kinematics import ArmGeometry

__all__ = ["ArmParams", "RobotArm", "ARM_DEFAULTS", "arm_energy", "arm_accel", "arm_rk4",
           "string_torque", "check_params", "read_sensor"]


@dataclass(frozen=True)
class ArmParams:
    """Physical parameters of the arm. SI units; angles in rad."""

    l1: float = 0.30
    """Primary link length (m). Paper Section 6.1."""
    l2: float = 0.19
    """Secondary link length (m). Paper Section 6.1."""
    q1_limit: float = math.radians(60.0)
    """Primary joint limit (rad), +/-60 deg. Paper Section 6.1."""
    q2_limit: float = math.pi
    """Secondary joint limit (rad), +/-180 deg. Paper Section 6.1."""
    m1: float = 0.10
    """Primary link mass (kg): a 25 x 3 mm aluminium bar of 0.30 m is 0.06 kg, plus fittings."""
    m2: float = 0.05
    """Secondary link mass (kg): same bar, 0.19 m, plus fittings."""
    m_elbow: float = 0.20
    """Mass at the elbow (kg): secondary gearmotor (~0.1 kg), bracket, potentiometer."""
    m_tip: float = 0.02
    """End-effector mass at the tip (kg)."""
    jr1: float = 0.03
    """Rotor inertia of motor 1 referred to the joint (kg m^2): ~7.5e-7 kg m^2 of a small
    motor's rotor times a ~200:1 reduction squared."""
    jr2: float = 0.01
    """Rotor inertia of motor 2 referred to the joint (kg m^2): ~4.5e-7 kg m^2 x 150^2."""
    km1: float = 1.9
    """Motor 1 torque = back-emf constant at the output shaft (N m/A = V s/rad): a 12 V
    high-reduction gearmotor of 60 rpm no-load (12 V / 6.3 rad/s) and 2 N m (~20 kg cm)
    stall torque, the class of motor a bench arm of this size is built with."""
    km2: float = 1.15
    """Motor 2 constant (N m/A): 12 V, 100 rpm no-load, 1 N m stall."""
    r1: float = 11.4
    """Motor 1 armature resistance (Ohm): stall current 1.05 A at 12 V."""
    r2: float = 13.8
    """Motor 2 armature resistance (Ohm): stall current 0.87 A at 12 V."""
    v_supply: float = 12.0
    """Supply voltage (V) of the H-bridges: ``V = v_supply * u``, ``|u| <= 1``."""
    b1: float = 0.02
    """Viscous friction of joint 1 (N m s/rad): gearbox and bearing."""
    b2: float = 0.01
    """Viscous friction of joint 2 (N m s/rad)."""
    fc1: float = 0.06
    """Coulomb friction of joint 1 (N m): ~3% of the stall torque, typical of spur gears."""
    fc2: float = 0.03
    """Coulomb friction of joint 2 (N m)."""
    coulomb_velocity: float = 0.1
    """Smoothing ``w_c`` of the Coulomb term ``Fc tanh(q'/w_c)`` (rad/s)."""
    gravity: float = 0.0
    """Gravity along ``-y`` (m/s^2); 0 = the arm moves in a horizontal plane (default)."""
    string_k1: float = 220.0
    """Stiffness of each primary-link string (N/m): an elastic cord. Torque 0.80 N m (40%
    of the motor's stall torque) at the 60 deg limit, 0.45 N m (23%) at 30 deg."""
    string_k2: float = 300.0
    """Stiffness of each secondary-link string (N/m). Torque 0.50 N m (50% of stall) at
    180 deg, 0.31 N m (31%) at 90 deg."""
    string_r1: float = 0.05
    """Lever (pulley radius) of the primary strings (m)."""
    string_r2: float = 0.02
    """Lever of the secondary strings (m)."""
    string_d0: float = 0.02
    """Pre-stretch of every string at the central position (m)."""
    adc_bits: int = 12
    """Resolution of the potentiometer ADC (bits). 12 bits, the bench arm's converter (docs/robot-arm.md)."""
    pot_range1: float = math.radians(300.0)
    """Electrical travel of the primary potentiometer (rad), centred: a 300 deg single-turn
    0-50 kOhm pot, so one ADC step is 1.28 mrad (0.073 deg)."""
    pot_range2: float = math.radians(370.0)
    """Electrical travel spanned by the secondary reading (rad): it must cover +/-180 deg."""
    pot_noise: float = 5e-4
    """Wiper and ADC noise, standard deviation (rad), ~0.4 ADC steps."""
    sensor_seed: int = 12345
    """Seed of the fixed sensor-noise sequence."""

    def with_string_scale(self, scale: float) -> "ArmParams":
        return replace(self, string_k1=self.string_k1 * scale,
                       string_k2=self.string_k2 * scale)

    @property
    def geometry(self) -> ArmGeometry:
        return ArmGeometry(self.l1, self.l2, self.q1_limit, self.q2_limit)

    def stall_torque(self) -> np.ndarray:
        """Motor stall torque at full supply (N m), ``k_m V_s / R``, per joint."""
        return np.array([self.km1 * self.v_supply / self.r1, self.km2 * self.v_supply / self.r2])

    def lumped(self):
        """Equivalent link masses, centre-of-mass distances and centroidal inertias.

        Link 1 = uniform bar ``m1`` + point mass ``m_elbow`` at ``L1``; link 2 = bar ``m2``
        + ``m_tip`` at ``L2``. Returns ``(M1, l1c, I1, M2, l2c, I2)``.
        """
        out = []
        for m, L, mp in ((self.m1, self.l1, self.m_elbow), (self.m2, self.l2, self.m_tip)):
            M = m + mp
            lc = (m * L / 2 + mp * L) / M
            I = m * L * L / 12 + m * (L / 2 - lc) ** 2 + mp * (L - lc) ** 2
            out += [M, lc, I]
        return tuple(out)


#: the documented defaults
ARM_DEFAULTS = ArmParams()

_POSITIVE = ("l1", "l2", "m1", "m2", "jr1", "jr2", "km1", "km2", "r1", "r2", "v_supply",
             "coulomb_velocity", "string_r1", "string_r2", "pot_range1", "pot_range2")
_NONNEG = ("m_elbow", "m_tip", "b1", "b2", "fc1", "fc2", "gravity", "string_k1", "string_k2",
           "string_d0", "pot_noise")


#: largest value of any physical parameter (SI units): far past any bench arm, and small
#: enough that inertias and energies (products of four parameters) stay finite
MAX_PARAM = 1e6


def check_params(p: ArmParams) -> None:
    """Raise :class:`ParameterError` naming (``ArmParams.<field>``) any non-physical
    parameter."""
    for name in _POSITIVE:
        v = getattr(p, name)
        if not (math.isfinite(v) and v > 0):
            raise ParameterError(f"ArmParams.{name}", f"expected a number > 0, got {v}")
        if v > MAX_PARAM:
            raise ParameterError(f"ArmParams.{name}", f"expected a number <= {MAX_PARAM:g}, "
                                                      f"got {v}")
    for name in _NONNEG:
        v = getattr(p, name)
        if not (math.isfinite(v) and v >= 0):
            raise ParameterError(f"ArmParams.{name}", f"expected a number >= 0, got {v}")
        if v > MAX_PARAM:
            raise ParameterError(f"ArmParams.{name}", f"expected a number <= {MAX_PARAM:g}, "
                                                      f"got {v}")
    if not 0 <= p.sensor_seed < 2 ** 63:
        raise ParameterError("ArmParams.sensor_seed", f"expected an integer 0 .. 2**63-1, got "
                                                      f"{p.sensor_seed}")
    if not 0 < p.q1_limit <= math.pi:
        raise ParameterError("ArmParams.q1_limit", "expected 0 < limit <= 180 deg")
    if not 0 < p.q2_limit <= math.pi:
        raise ParameterError("ArmParams.q2_limit", "expected 0 < limit <= 180 deg")
    if not 2 <= p.adc_bits <= 24:
        raise ParameterError("ArmParams.adc_bits", f"expected 2 .. 24 bits, got {p.adc_bits}")
    if p.pot_range1 < 2 * p.q1_limit:
        raise ParameterError("ArmParams.pot_range1", "the potentiometer must cover the joint "
                                                     "range")
    if p.pot_range2 < 2 * p.q2_limit:
        raise ParameterError("ArmParams.pot_range2", "the potentiometer must cover the joint "
                                                     "range")


# ------------------------------------------------------------- pure dynamics
try:  # the kernels below are plain Python; numba compiles them when it is installed
    from numba import njit as _numba_njit

    def _njit(fn):
        with numba_cache():          # cached in the user cache (umodel._jitcache)
            return _numba_njit(cache=True, fastmath=False)(fn)
except ImportError:  # pragma: no cover
    def _njit(fn):
        return fn

#: layout of the constants vector handed to the kernels
_CNAMES = ("a11", "a11c", "a12", "a12c", "a22", "h", "g1", "g2", "kv1", "kv2", "be1", "be2",
           "b1", "b2", "fc1", "fc2", "wc", "k1", "k2", "r1", "r2", "d0", "lim1", "lim2")
_CI = {n: i for i, n in enumerate(_CNAMES)}


def _consts(p: ArmParams, load: bool, motors: bool = True) -> dict:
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


@_njit
def string_torque(q, k, r, d0):
    """Torque (N m) the two strings of one joint resist ``q`` with: ``r (T_+ - T_-)``."""
    tp = k * max(0.0, d0 + r * q)
    tm = k * max(0.0, d0 - r * q)
    return r * (tp - tm)


@_njit
def arm_accel(q1, q2, w1, w2, u1, u2, c):
    """``q''`` of Eq. (1) at drive commands ``u`` (the constants ``c`` as ``_CNAMES``)."""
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


@_njit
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
        # hard stops (inelastic): clamp, and stop any motion into the stop
        if q1 > lim1:
            q1 = lim1
            w1 = min(w1, 0.0)
        elif q1 < -lim1:
            q1 = -lim1
            w1 = max(w1, 0.0)
        if q2 > lim2:
            q2 = lim2
            w2 = min(w2, 0.0)
        elif q2 < -lim2:
            q2 = -lim2
            w2 = max(w2, 0.0)
    return q1, q2, w1, w2


@_njit
def read_sensor(q, lo, lsb, top, noise):
    code = np.floor((q + noise - lo) / lsb + 0.5)
    code = min(max(code, 0.0), top)
    return lo + code * lsb


def arm_energy(q, w, params: ArmParams, load: bool = True) -> float:
    """Kinetic + gravity + string potential energy (J) of the state ``(q, q')``."""
    c = _consts(params, load)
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


# --------------------------------------------------------------------- plant
@dataclass(frozen=True, eq=False)
class RobotArm(Plant):
    """The 2-DoF arm: input the two drive commands ``u`` (duty, -1..1), output the joint
    angle readings (rad). See the module doc for the model.

    Parameters
    ----------
    params : ArmParams
    load : {"none", "strings"}
    string_stiffness_scale : float
        Multiplies ``string_k1`` and ``string_k2``.
    dt : float
        Sample time (s); default 0.1 s. The paper does not state it. The U-model IMC is a
        one-step-ahead inverse, so it can only act when one sample is long enough for the
        input to move the angle by more than the sensor noise; with this arm's mechanical
        time constants (~0.17 s and ~0.11 s) that needs a sample of the order of 0.1 s
        (docs/robot-arm.md shows 0.01 s and 0.05 s too). The PID is tuned at the same dt.
    substeps : int
        RK4 steps per sample (default 8: 12.5 ms steps).
    motor_torque_off : bool
        Disconnect the motors (no drive and no back-emf braking): for energy checks.
    """

    params: ArmParams = ARM_DEFAULTS
    load: str = "none"
    string_stiffness_scale: float = 1.0
    dt: float = 0.1
    substeps: int = 8
    motor_torque_off: bool = False
    kind: str = "robot-arm"
    output_names: tuple = ("theta1", "theta2")
    input_names: tuple = ("u1", "u2")
    _c: dict = field(init=False, repr=False)

    def __post_init__(self):
        if self.load not in ("none", "strings"):
            raise ParameterError("RobotArm.load", f"expected 'none' or 'strings', got {self.load!r}")
        if not (math.isfinite(self.string_stiffness_scale) and self.string_stiffness_scale >= 0):
            raise ParameterError("RobotArm.string_stiffness_scale", "expected a number >= 0")
        if not (math.isfinite(self.dt) and self.dt > 0):
            raise ParameterError("RobotArm.dt", f"expected a number > 0, got {self.dt}")
        if self.substeps < 1:
            raise ParameterError("RobotArm.substeps", "expected an integer >= 1")
        check_params(self.params)
        eff = self.params.with_string_scale(self.string_stiffness_scale)
        object.__setattr__(self, "p", 2)
        object.__setattr__(self, "m", 2)
        object.__setattr__(self, "u_min", -np.ones(2))
        object.__setattr__(self, "u_max", np.ones(2))
        c = _consts(eff, self.load == "strings", motors=not self.motor_torque_off)
        object.__setattr__(self, "_c", c)
        object.__setattr__(self, "_cv", np.array([c[n] for n in _CNAMES], float))
        object.__setattr__(self, "_eff", eff)
        h = self.dt / self.substeps
        lam = self.fastest_rate()
        # RK4 is stable on the negative real axis up to h lambda = 2.78; keep a margin and
        # resolve oscillations (h omega <= 1) so that the sample is honestly integrated
        if h * lam > 1.0:
            key, why = self._too_fast_key(h)
            raise ParameterError(key, f"sample time {self.dt:g} s with {self.substeps} "
                                   f"RK4 substeps gives h = {h:.3g} s, too long for the "
                                   f"arm's fastest rate {lam:.3g} 1/s{why} (need h <= "
                                   f"{1.0 / lam:.3g} s: lower dt or raise substeps)")
        bits = eff.adc_bits
        lsb = np.array([eff.pot_range1, eff.pot_range2]) / (2 ** bits - 1)
        object.__setattr__(self, "_lsb", lsb)
        object.__setattr__(self, "_adc_lo", -0.5 * np.array([eff.pot_range1, eff.pot_range2]))
        object.__setattr__(self, "_adc_max", float(2 ** bits - 1))
        rng = np.random.default_rng(eff.sensor_seed)
        object.__setattr__(self, "_noise", eff.pot_noise * rng.standard_normal((1 << 16, 2)))

    def _too_fast_key(self, h: float) -> tuple[str, str]:
        """The key to name when the sample is too long for the fastest rate: the strings'
        stiffness when the arm without strings would be fine at ``h``, else ``dt``."""
        if self.load != "strings":
            return "RobotArm.dt", ""
        bare = _consts(self._eff, False, motors=not self.motor_torque_off)
        if h * self._fastest_rate(bare) > 1.0:
            return "RobotArm.dt", ""
        given = [k for k in ("string_k1", "string_k2", "string_r1", "string_r2")
                 if getattr(self.params, k) != getattr(ARM_DEFAULTS, k)]
        key = ("RobotArm.string_stiffness_scale" if self.string_stiffness_scale != 1.0
               or not given else f"ArmParams.{given[0]}")
        return key, " set by the strings' stiffness"

    # ---------------------------------------------------------------- facts
    @property
    def effective_params(self) -> ArmParams:
        """Parameters with the string stiffness scale applied."""
        return self._eff

    @property
    def geometry(self) -> ArmGeometry:
        return self.params.geometry

    def fastest_rate(self) -> float:
        """Upper estimate of the fastest rate (1/s) of the linearised dynamics."""
        return self._fastest_rate(self._c)

    @staticmethod
    def _fastest_rate(c: dict) -> float:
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

    def string_torque(self, q) -> np.ndarray:
        """String load torque (N m) per joint at angles ``q`` (0 without load)."""
        c = self._c
        return np.array([string_torque(float(q[0]), c["k1"], c["r1"], c["d0"]),
                         string_torque(float(q[1]), c["k2"], c["r2"], c["d0"])])

    # ---------------------------------------------------------------- Plant API
    # state = (q1, q2, w1, w2, k): angles (rad), rates (rad/s), sample index
    def initial_state(self):
        """At rest in the central position ``q = 0`` (strings balanced, motors off)."""
        return (0.0, 0.0, 0.0, 0.0, 0)

    def angles(self, state) -> np.ndarray:
        """True joint angles (rad)."""
        return np.array([state[0], state[1]])

    @property
    def output_resolution(self) -> np.ndarray:
        """One step of the 12-bit potentiometer reading, per joint (rad)."""
        return self._lsb.copy()

    def output(self, state) -> np.ndarray:
        """Potentiometer readings (rad): true angle + wiper noise, 12-bit quantised."""
        n = self._noise[state[4] % len(self._noise)]
        lo, lsb = self._adc_lo, self._lsb
        return np.array([read_sensor(state[0], lo[0], lsb[0], self._adc_max, n[0]),
                         read_sensor(state[1], lo[1], lsb[1], self._adc_max, n[1])])

    def step(self, state, u):
        """RK4 over one sample with ``u`` (clipped) held; joints stopped at their limits."""
        u1 = min(1.0, max(-1.0, float(u[0])))
        u2 = min(1.0, max(-1.0, float(u[1])))
        q1, q2, w1, w2 = arm_rk4(state[0], state[1], state[2], state[3], u1, u2, self._cv,
                                 self.dt / self.substeps, self.substeps)
        return (q1, q2, w1, w2, state[4] + 1)

    def steady_state(self, u) -> np.ndarray:
        """Angles held at rest by a constant command ``u``: motor stall torque balances the
        string load and gravity (Coulomb friction ignored).

        Raises
        ------
        UnreachableError
            Without load and gravity nothing balances a non-zero torque (the joint runs
            to its stop).
        """
        from scipy.optimize import brentq, fsolve
        c = self._c
        u = self.clip(u)
        tau = np.array([c["kv1"] * u[0], c["kv2"] * u[1]])
        if c["k1"] == 0 and c["k2"] == 0 and c["g1"] == 0 and c["g2"] == 0:
            raise UnreachableError("robot-arm: without load or gravity a constant voltage has "
                                   "no equilibrium (the joint runs to its stop)")
        lim = self.params.geometry.limits
        if c["g1"] == 0 and c["g2"] == 0:
            out = np.zeros(2)
            for i, (k, r) in enumerate(((c["k1"], c["r1"]), (c["k2"], c["r2"]))):
                def res(q, k=k, r=r, t=tau[i]):
                    return string_torque(q, k, r, c["d0"]) - t
                if k == 0:
                    out[i] = math.copysign(lim[i], tau[i]) if tau[i] else 0.0
                elif res(lim[i]) <= 0:
                    out[i] = lim[i]
                elif res(-lim[i]) >= 0:
                    out[i] = -lim[i]
                else:
                    out[i] = brentq(res, -lim[i], lim[i], xtol=1e-12)
            return out

        def res(q):
            c12 = math.cos(q[0] + q[1])
            g = np.array([c["g1"] * math.cos(q[0]) + c["g2"] * c12, c["g2"] * c12])
            return g + self.string_torque(q) - tau
        q, _, ier, _ = fsolve(res, np.zeros(2), full_output=True)
        if ier != 1:
            raise UnreachableError("robot-arm: no static equilibrium found for this input")
        return np.clip(q, -lim, lim)

    def no_load(self) -> "RobotArm":
        """The same arm without the strings."""
        return replace(self, load="none")

    def kernel_args(self) -> tuple:
        """What compiled closed loops of the arm take (:func:`arm_rk4`, :func:`read_sensor`):
        ``(constants, substep, substeps, sensor_noise, adc_low, adc_lsb, adc_max)``."""
        return (self._cv, self.dt / self.substeps, self.substeps, self._noise,
                self._adc_lo, self._lsb, self._adc_max)
