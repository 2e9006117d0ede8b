"""The paper's 2-DoF robot arm (Section 6.1) as a plant: :class:`RobotArm`.

Its parameters are :class:`~umodel.plants.arm_params.ArmParams`, its equations of motion,
hard stops and RK4 integration :mod:`umodel.plants.arm_dynamics`, its geometry
:mod:`umodel.plants.kinematics`; every public name of the three is importable from here
too.

Measurement: each angle is read by a potentiometer into a 12-bit ADC spanning the
potentiometer's electrical range, with wiper noise of standard deviation ``pot_noise``
(rad). The noise is a fixed pseudo-random sequence indexed by the sample number (seeded
by ``sensor_seed``), so ``output(state)`` stays a pure function of the state. The
plant's ``y°`` is this reading (its error to the true angle is below ~2 mrad);
:meth:`RobotArm.angles` gives the true angles.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

import numpy as np

from ..errors import ParameterError, UnreachableError
from ..params import check_fields, param
from . import arm_dynamics as _dyn
from .arm_dynamics import (CONST_NAMES, _njit, arm_constants, arm_energy,  # noqa: F401
                           fastest_rate)
from .arm_params import ARM_DEFAULTS, MAX_PARAM, ArmParams, check_params  # noqa: F401
from .base import Plant
from .kinematics import ArmGeometry

__all__ = ["ArmParams", "RobotArm", "ARM_DEFAULTS", "arm_energy", "arm_accel", "arm_rk4",
           "string_torque", "check_params", "read_sensor", "DT_RANGE", "MAX_STRING_SCALE",
           "MAX_SUBSTEPS"]

#: sample times of the arm (s): a 1 MHz loop to one sample per 10 s
DT_RANGE = (1e-6, 10.0)
#: largest ``string_stiffness_scale`` (strings a million times the documented ones)
MAX_STRING_SCALE = 1e6
#: most RK4 steps per sample
MAX_SUBSTEPS = 1000


@dataclass(frozen=True, eq=False)
class RobotArm(Plant):
    """The 2-DoF arm: input the two drive commands ``u`` (duty, -1..1), output the joint
    angle readings (rad). The model is :mod:`umodel.plants.arm_dynamics`.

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
    load: str = param("none", choices=("none", "strings"),
                      doc="the elastic-string load of Section 6.1: `none` or `strings`")
    string_stiffness_scale: float = param(1.0, min=0.0, max=MAX_STRING_SCALE,
                                          doc="multiplies `string_k1` and `string_k2`")
    dt: float = param(0.1, min=DT_RANGE[0], max=DT_RANGE[1],
                      doc="sample time (s), see docs/robot-arm.md")
    substeps: int = param(8, min=1, max=MAX_SUBSTEPS, doc="RK4 steps per sample")
    motor_torque_off: bool = param(False, doc="disconnect the motors (no drive and no "
                                              "back-emf braking): for energy checks")
    kind: str = "robot-arm"
    output_names: tuple = ("theta1", "theta2")
    input_names: tuple = ("u1", "u2")
    _c: dict = field(init=False, repr=False)

    def __post_init__(self):
        check_fields(self)                 # RobotArm.load, .dt, ... against their params
        check_params(self.params)          # ArmParams.<field>
        eff = self.params.with_string_scale(self.string_stiffness_scale)
        object.__setattr__(self, "p", 2)
        object.__setattr__(self, "m", 2)
        object.__setattr__(self, "u_min", -np.ones(2))
        object.__setattr__(self, "u_max", np.ones(2))
        c = arm_constants(eff, self.load == "strings", motors=not self.motor_torque_off)
        object.__setattr__(self, "_c", c)
        object.__setattr__(self, "_cv", np.array([c[n] for n in CONST_NAMES], float))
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
        bare = arm_constants(self._eff, False, motors=not self.motor_torque_off)
        if h * fastest_rate(bare) > 1.0:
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
        return fastest_rate(self._c)

    def string_torque(self, q) -> np.ndarray:
        """String load torque (N m) per joint at angles ``q`` (0 without load)."""
        c = self._c
        return np.array([_dyn.string_torque(float(q[0]), c["k1"], c["r1"], c["d0"]),
                         _dyn.string_torque(float(q[1]), c["k2"], c["r2"], c["d0"])])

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
        return np.array([_dyn.read_sensor(state[0], lo[0], lsb[0], self._adc_max, n[0]),
                         _dyn.read_sensor(state[1], lo[1], lsb[1], self._adc_max, n[1])])

    def step(self, state, u):
        """RK4 over one sample with ``u`` (clipped) held; joints stopped at their limits."""
        u1 = min(1.0, max(-1.0, float(u[0])))
        u2 = min(1.0, max(-1.0, float(u[1])))
        q1, q2, w1, w2 = _dyn.arm_rk4(state[0], state[1], state[2], state[3], u1, u2,
                                      self._cv, self.dt / self.substeps, self.substeps)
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
                    return _dyn.string_torque(q, k, r, c["d0"]) - t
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


def __getattr__(name):
    # the compiled kernels of arm_dynamics, compiled (or loaded) when first looked up
    if name in _dyn._KERNELS:
        return getattr(_dyn, name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
