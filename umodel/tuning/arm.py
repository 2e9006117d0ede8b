"""Controllers tuned for the paper's robot arm (Section 6.1): the recommended U-model IMC,
the paper's own, and the PID baseline tuned on the arm (docs/robot-arm.md).

The arm knows no controller; these presets know the arm.
"""

from __future__ import annotations

import os

import numpy as np

from ..control.imc import IMCConfig
from ..control.pid import PIDGains
from ..inversion import NewtonOptions
from ..model import A0Spec
from .._jitcache import install_kernel_locator
from ..plants import arm_dynamics
from ..plants.robot_arm import RobotArm, _njit, arm_rk4, read_sensor

# the compiled tuning loop calls the arm's kernels: its disk cache is keyed on both files
install_kernel_locator(os.path.dirname(os.path.abspath(__file__)), ("arm.py",),
                       depends=(arm_dynamics.__file__,))

__all__ = ["default_arm_controller", "paper_arm_controller", "tune_arm_pid", "pid_itae",
           "pid_arm_errors", "pid_tuning_reference", "PID_TUNING"]


def default_arm_controller(arm=None) -> IMCConfig:
    """The project's recommended U-model IMC for the arm (see docs/robot-arm.md).

    The chatter hand-over (S5 of :mod:`umodel.control.supervisor`) is off: at the arm's
    0.1 s its one-step inverse moves the duty a lot from sample to sample yet settles
    each joint on its target, and the receding horizon S5 would hand over to trades that
    steady accuracy for a lower RMSE."""
    from ..control.supervisor import SupervisorOptions
    return IMCConfig(degree=1, a0=A0Spec(kind="arx", output_lags=2, input_lags=1),
                     estimator="rls", learning_rate=0.999, feedback_filter=1.0,
                     newton=NewtonOptions(restarts=False),
                     supervisor=SupervisorOptions(handover_chatter=0.0))


def paper_arm_controller(arm=None) -> IMCConfig:
    """The paper's arm controller (Section 6.1): M = 3, ``A_0`` a 2-in 2-out RBF network of
    2 neurons of width 1, LMS at 0.05; no supervisor (the paper has none)."""
    from ..control.supervisor import SupervisorOptions
    return IMCConfig(degree=3, a0=A0Spec(kind="rbf", rbf_neurons=2, rbf_width=1.0),
                     estimator="lms", learning_rate=0.05, feedback_filter=1.0,
                     regressor_outputs="measured",
                     supervisor=SupervisorOptions(enabled=False))


@_njit
def _pid_arm_run(gains, nfilt, c, h, nsub, ref, noise, lo, lsb, top, err):
    """Closed loop of the arm with :class:`~umodel.control.pid.PIDController` (identity
    decoupler, ``u0 = 0``, limits +/-1), the same update line by line; fills ``err`` with
    ``r(t) - y°(t)`` and returns False if the run left the finite numbers."""
    n = err.shape[0]
    q1 = q2 = w1 = w2 = 0.0
    I1 = I2 = D1 = D2 = 0.0
    yp1 = yp2 = 0.0
    a = 1.0 / (1.0 + nfilt)
    nn = noise.shape[0]
    for t in range(n):
        y1 = read_sensor(q1, lo[0], lsb[0], top, noise[t % nn, 0])
        y2 = read_sensor(q2, lo[1], lsb[1], top, noise[t % nn, 1])
        err[t, 0] = ref[t, 0] - y1
        err[t, 1] = ref[t, 1] - y2
        e1 = ref[t + 1, 0] - y1
        e2 = ref[t + 1, 1] - y2
        if t == 0:
            dy1 = dy2 = 0.0
        else:
            dy1, dy2 = y1 - yp1, y2 - yp2
        D1 = a * D1 - gains[4] * (1 - a) * dy1
        D2 = a * D2 - gains[5] * (1 - a) * dy2
        yp1, yp2 = y1, y2
        In1, In2 = I1 + gains[2] * e1, I2 + gains[3] * e2
        r1 = gains[0] * e1 + In1 + D1
        r2 = gains[1] * e2 + In2 + D2
        u1, u2 = min(1.0, max(-1.0, r1)), min(1.0, max(-1.0, r2))
        if u1 != r1 or u2 != r2:
            p1, p2 = r1 - u1, r2 - u2
            if p1 != 0 and np.sign(gains[2] * e1) == np.sign(p1):
                In1 = I1
            if p2 != 0 and np.sign(gains[3] * e2) == np.sign(p2):
                In2 = I2
            u1 = min(1.0, max(-1.0, gains[0] * e1 + In1 + D1))
            u2 = min(1.0, max(-1.0, gains[1] * e2 + In2 + D2))
        I1, I2 = In1, In2
        q1, q2, w1, w2 = arm_rk4(q1, q2, w1, w2, u1, u2, c, h, nsub)
        if not (np.isfinite(q1) and np.isfinite(q2)):
            return False
    return True


#: tuning experiment of :func:`tune_arm_pid`: targets, hold (s), seed
PID_TUNING = {"targets": 8, "hold_s": 2.0, "seed": 2024, "derivative_filter": 10.0}


def pid_tuning_reference(arm: "RobotArm") -> np.ndarray:
    """The fixed no-load step sequence the PID is tuned on (``PID_TUNING``)."""
    from ..plants.kinematics import random_targets
    rng = np.random.default_rng(PID_TUNING["seed"])
    _, joints = random_targets(PID_TUNING["targets"], rng, arm.geometry)
    hold = max(1, int(round(PID_TUNING["hold_s"] / arm.dt)))
    n = hold * len(joints)
    idx = np.minimum(np.arange(n + 1) // hold, len(joints) - 1)
    return joints[idx]


def pid_arm_errors(arm: "RobotArm", gains, reference: np.ndarray,
                   derivative_filter: float = 10.0) -> np.ndarray:
    """The tracking errors ``r(t) - y°(t)`` of one noise-free closed loop of the arm with
    :class:`~umodel.control.pid.PIDController` (identity decoupler, ``u0 = 0``), compiled:
    the run :func:`pid_itae` scores and :func:`tune_arm_pid` repeats.

    Parameters
    ----------
    arm : RobotArm
    gains : array_like, (6,)
        ``(kp1, kp2, ki1, ki2, kd1, kd2)``.
    reference : (n + 1, 2) array
        Joint set points ``r(0..n)``.
    derivative_filter : float
        ``N`` of the derivative filter.

    Returns
    -------
    (n, 2) array
        All NaN when the run left the finite numbers.
    """
    err = np.empty((len(reference) - 1, 2))
    cv, h, nsub, noise, lo, lsb, top = arm.kernel_args()
    ok = _pid_arm_run(np.asarray(gains, float), float(derivative_filter), cv, h, nsub,
                      np.asarray(reference, float), noise, lo, lsb, top, err)
    if not ok:
        err[:] = np.nan
    return err


def pid_itae(arm: "RobotArm", gains: np.ndarray, reference: np.ndarray,
             derivative_filter: float = 10.0) -> float:
    """ITAE of the PID on ``arm``: per joint, ``sum |e| t_k dt`` with ``t_k`` the time since
    the last set-point change, divided by the joint's mean step size; summed over joints."""
    n = len(reference) - 1
    err = pid_arm_errors(arm, gains, reference, derivative_filter)
    if not np.all(np.isfinite(err)):
        return 1e30
    r = reference[:n]
    change = np.r_[0, np.flatnonzero(np.any(np.diff(r, axis=0) != 0, axis=1)) + 1]
    since = np.arange(n) - np.repeat(change, np.diff(np.r_[change, n]))
    steps = np.abs(np.diff(np.vstack([np.zeros(2), r[change]]), axis=0)).mean(axis=0)
    scale = np.maximum(steps, 1e-6)
    return float(np.sum(since[:, None] * arm.dt * np.abs(err) / scale) * arm.dt)


_PID_CACHE: dict = {}


def tune_arm_pid(arm: "RobotArm"):
    """The no-load PID baseline: per-joint ``(kp, ki, kd)`` minimising :func:`pid_itae`.

    The procedure: the arm without strings, the fixed step sequence of
    :func:`pid_tuning_reference` (8 random reachable tip targets, 2 s each), the real
    sensor (quantisation and noise) in the loop, Nelder-Mead on the logarithms of the six
    gains from two starts. The result is cached per arm. Gains act on the duty command
    per radian of error (``u = kp e + ...``, saturating at +/-1).
    """
    from scipy.optimize import minimize

    key = (arm.params, arm.load, arm.string_stiffness_scale, arm.dt, arm.substeps,
           arm.motor_torque_off)
    if key in _PID_CACHE:
        return _PID_CACHE[key]
    ref = pid_tuning_reference(arm)
    nf = PID_TUNING["derivative_filter"]

    def cost(lg):
        return pid_itae(arm, np.exp(lg), ref, nf)

    best = None
    for kp, ki, kd in ((2.0, 0.02, 0.05), (8.0, 0.1, 0.3)):
        x0 = np.log([kp, kp, ki, ki, kd, kd])
        r = minimize(cost, x0, method="Nelder-Mead",
                     options={"maxfev": 600, "xatol": 1e-3, "fatol": 1e-6})
        if best is None or r.fun < best.fun:
            best = r
    g = np.exp(best.x)
    gains = PIDGains(kp=g[0:2].copy(), ki=g[2:4].copy(), kd=g[4:6].copy(),
                     derivative_filter=nf, decoupler=None, u0=np.zeros(2))
    _PID_CACHE[key] = gains
    return gains
