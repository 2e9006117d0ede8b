"""Physical parameters of the paper's 2-DoF robot arm (Section 6.1): :class:`ArmParams`.

Each field carries its type, default, bounds and documentation (:func:`umodel.params.param`),
so the checks here, the ``[plant] type = "robot-arm"`` keys of a run file
(:mod:`umodel.config.arm`) and their table in docs/configuration.md share one declaration.

The link lengths and joint limits are the paper's, inherited from
:class:`~umodel.plants.kinematics.ArmGeometry`; the rest are the paper's silence filled
with values of the kind of bench arm it shows (aluminium bar links, 12 V metal gearmotors,
0-50 kOhm potentiometers), documented field by field.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields, replace

import numpy as np

from ..errors import ParameterError
from ..params import MAX_PHYSICAL, check_value, param
from .kinematics import ArmGeometry

__all__ = ["ArmParams", "ARM_DEFAULTS", "MAX_PARAM", "check_params"]

#: largest value of any physical parameter of the arm (SI units), see
#: :data:`umodel.params.MAX_PHYSICAL`
MAX_PARAM = MAX_PHYSICAL


def _positive(default, doc):
    return param(default, doc=doc, min=0, strict_min=True, max=MAX_PARAM)


def _nonneg(default, doc):
    return param(default, doc=doc, min=0, max=MAX_PARAM)


@dataclass(frozen=True)
class ArmParams(ArmGeometry):
    """Physical parameters of the arm. SI units; angles in rad.

    The first four fields (``l1``, ``l2``, ``q1_limit``, ``q2_limit``) are the
    :class:`~umodel.plants.kinematics.ArmGeometry` the arm is built on.

    :func:`check_params` checks them (the arm does, when it is made from them): the
    effective parameters of a scaled string load (:meth:`with_string_scale`) are derived,
    not given, and may pass the bound of a given stiffness.
    """

    m1: float = _positive(0.10, "primary link mass (kg): a 25 x 3 mm aluminium bar of "
                                "0.30 m is 0.06 kg, plus fittings")
    m2: float = _positive(0.05, "secondary link mass (kg): same bar, 0.19 m, plus fittings")
    m_elbow: float = _nonneg(0.20, "mass at the elbow (kg): secondary gearmotor (~0.1 kg), "
                                   "bracket, potentiometer")
    m_tip: float = _nonneg(0.02, "end-effector mass at the tip (kg)")
    jr1: float = _positive(0.03, "rotor inertia of motor 1 referred to the joint (kg m^2): "
                                 "~7.5e-7 kg m^2 of a small motor's rotor times a ~200:1 "
                                 "reduction squared")
    jr2: float = _positive(0.01, "rotor inertia of motor 2 referred to the joint (kg m^2): "
                                 "~4.5e-7 kg m^2 x 150^2")
    km1: float = _positive(1.9, "motor 1 torque = back-emf constant at the output shaft "
                                "(N m/A = V s/rad): a 12 V high-reduction gearmotor of 60 rpm "
                                "no-load (12 V / 6.3 rad/s) and 2 N m (~20 kg cm) stall "
                                "torque, the class of motor a bench arm of this size is "
                                "built with")
    km2: float = _positive(1.15, "motor 2 constant (N m/A): 12 V, 100 rpm no-load, 1 N m "
                                 "stall")
    r1: float = _positive(11.4, "motor 1 armature resistance (Ohm): stall current 1.05 A at "
                                "12 V")
    r2: float = _positive(13.8, "motor 2 armature resistance (Ohm): stall current 0.87 A at "
                                "12 V")
    v_supply: float = _positive(12.0, "supply voltage (V) of the H-bridges: "
                                      "`V = v_supply * u`, `|u| <= 1`")
    b1: float = _nonneg(0.02, "viscous friction of joint 1 (N m s/rad): gearbox and bearing")
    b2: float = _nonneg(0.01, "viscous friction of joint 2 (N m s/rad)")
    fc1: float = _nonneg(0.06, "Coulomb friction of joint 1 (N m): ~3% of the stall torque, "
                               "typical of spur gears")
    fc2: float = _nonneg(0.03, "Coulomb friction of joint 2 (N m)")
    coulomb_velocity: float = _positive(0.1, "smoothing `w_c` of the Coulomb term "
                                             "`Fc tanh(q'/w_c)` (rad/s)")
    gravity: float = _nonneg(0.0, "gravity along `-y` (m/s^2); 0 = the arm moves in a "
                                  "horizontal plane")
    string_k1: float = _nonneg(220.0, "stiffness of each primary-link string (N/m): an "
                                      "elastic cord. Torque 0.80 N m (40% of the motor's "
                                      "stall torque) at the 60 deg limit, 0.45 N m (23%) at "
                                      "30 deg")
    string_k2: float = _nonneg(300.0, "stiffness of each secondary-link string (N/m). Torque "
                                      "0.50 N m (50% of stall) at 180 deg, 0.31 N m (31%) at "
                                      "90 deg")
    string_r1: float = _positive(0.05, "lever (pulley radius) of the primary strings (m)")
    string_r2: float = _positive(0.02, "lever of the secondary strings (m)")
    string_d0: float = _nonneg(0.02, "pre-stretch of every string at the central position (m)")
    adc_bits: int = param(12, doc="resolution of the potentiometer ADC (bits): 12, the "
                                  "bench arm's converter (docs/robot-arm.md)", min=2, max=24)
    pot_range1: float = _positive(math.radians(300.0), "electrical travel of the primary "
                                  "potentiometer (rad), centred: a 300 deg single-turn "
                                  "0-50 kOhm pot, so one ADC step is 1.28 mrad (0.073 deg); "
                                  "at least twice `q1_limit`")
    pot_range2: float = _positive(math.radians(370.0), "electrical travel spanned by the "
                                  "secondary reading (rad): it must cover +/-180 deg (at "
                                  "least twice `q2_limit`)")
    pot_noise: float = _nonneg(5e-4, "wiper and ADC noise, standard deviation (rad), ~0.4 "
                                     "ADC steps")
    sensor_seed: int = param(12345, doc="seed of the fixed sensor-noise sequence", min=0,
                             max=2 ** 63 - 1)

    def with_string_scale(self, scale: float) -> "ArmParams":
        return replace(self, string_k1=self.string_k1 * scale,
                       string_k2=self.string_k2 * scale)

    @property
    def geometry(self) -> ArmGeometry:
        """The link lengths and joint limits alone (for :mod:`umodel.plants.kinematics`)."""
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


_LIMITS = ("q1_limit", "q2_limit")


def check_params(p: ArmParams) -> None:
    """Raise :class:`ParameterError` naming (``ArmParams.<field>``) the first non-physical
    parameter.

    The order: the parameters that must be > 0, then those that must be >= 0 (each in
    field order), the sensor seed, the joint limits, the ADC resolution, and last the
    potentiometer ranges, which must cover the joints' ranges.
    """
    specs = [(f.name, f.metadata["param"]) for f in fields(p)]
    numbers = [(n, s) for n, s in specs if s.kind is float and n not in _LIMITS]
    for name, spec in sorted(numbers, key=lambda ns: not ns[1].strict_min):
        check_value(spec, getattr(p, name), f"ArmParams.{name}")
    check_value(dict(specs)["sensor_seed"], p.sensor_seed, "ArmParams.sensor_seed")
    for name in _LIMITS:
        v = getattr(p, name)
        if not (isinstance(v, (int, float)) and 0 < v <= math.pi):
            raise ParameterError(f"ArmParams.{name}", "expected 0 < limit <= 180 deg")
    check_value(dict(specs)["adc_bits"], p.adc_bits, "ArmParams.adc_bits")
    for name, limit in (("pot_range1", p.q1_limit), ("pot_range2", p.q2_limit)):
        if getattr(p, name) < 2 * limit:
            raise ParameterError(f"ArmParams.{name}", "the potentiometer must cover the "
                                                     "joint range")


#: the documented defaults
ARM_DEFAULTS = ArmParams()
