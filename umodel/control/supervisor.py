"""The supervisor that keeps the adaptation of the U-model controller alive.

An adaptive inverse can lock itself up. When the model's input gain is wrong (of the
wrong sign, or zero where the input sits), the inverse's answer does not move the output
towards the target, the input settles (often on a limit), and a constant input teaches
the estimator nothing: Eq. 17's update needs a regressor that varies. Nothing inside the
loop breaks that circle. The supervisor watches from outside it, and after the start-up
excitation counts, per sample ``t`` (numbered S1-S3 here; the paper has no supervisor):

* the tracking error, in units of the output range seen in the start-up,
  ``epsilon(t) = max_i |r_i(t) - y_i(t)| / y_range_i``;                           (S1)
* whether the loop is stuck: the input did not move (every ``|U_k(t) - U_k(t-1)|``
  at most 0.1 % of its range), or an input is on a limit, or the model's gain
  disagrees in sign with what the data show: over the current streak,
  ``sum dU_k(t-1) dy_k(t)`` has the opposite sign to the model's ``dY_k/dU_k`` (Eq. 10)
  for some channel ``k`` (square plants; the diagonal).                          (S2)

A sample with ``epsilon(t) > tolerance`` and a stuck loop extends a streak; the streak
ends when the loop is not stuck, when the error falls below the tolerance, or when it
falls below 0.8 of its value at the start of the streak (the loop is making progress: a
slow plant settling with its input on a limit is not locked up). After ``after`` samples
of streak the supervisor intervenes (S3): for ``steps`` samples the input is a random
staircase like the start-up's (levels uniform in the central ``excitation_band`` of the
limits, each held ``excitation_hold`` samples), and the RLS covariance is re-opened to
its initial ``P(0) = p0 I`` (the parameters are kept). Then it hands back to the
inverse. Each intervention is counted (``reexcitations`` in the run's summary).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..params import check_fields, param

__all__ = ["SupervisorOptions", "Supervisor", "STILL", "PROGRESS"]

#: an input counts as not moving when it moved at most this fraction of its range
STILL = 1e-3
#: a streak ends when the error falls below this fraction of its value at the start
PROGRESS = 0.8


@dataclass(frozen=True)
class SupervisorOptions:
    """Settings of the supervisor (``[controller] supervisor`` etc.)."""

    enabled: bool = param(False, doc="watch the loop and re-excite it when it is locked up "
                          "(S1-S3)")
    after: int = param(50, doc="samples of persisting error with a stuck loop before an "
                       "intervention", min=1, max=1_000_000)
    tolerance: float = param(0.1, doc="error that persists, as a fraction of the output "
                             "range of the start-up", min=0.0, strict_min=True)
    steps: int = param(40, doc="samples of re-excitation per intervention", min=1,
                       max=1_000_000)

    def __post_init__(self):
        check_fields(self)


class Supervisor:
    """State of the supervisor of one controller (S1-S3).

    Parameters
    ----------
    options : SupervisorOptions
    u_min, u_max : (m,) arrays
    """

    def __init__(self, options: SupervisorOptions, u_min, u_max):
        self.options = options
        self.u_min = np.asarray(u_min, float)
        self.u_max = np.asarray(u_max, float)
        self.span = self.u_max - self.u_min
        self.reexcitations = 0
        self.remaining = 0
        self._streak = 0
        self._eps_ref = np.inf
        self._corr = None
        self._y_last = None
        self._du_last = None

    @property
    def active(self) -> bool:
        """Re-exciting now."""
        return self.remaining > 0

    def _restart_streak(self):
        self._streak = 0
        self._eps_ref = np.inf
        self._corr = None

    def observe(self, y, r_now, y_range, u_prev, u_prev2, gain_diag=None) -> bool:
        """Take the sample ``t`` (closed loop) and say whether to start re-exciting.

        Parameters
        ----------
        y : (p,) array
            ``y(t)``, measured.
        r_now : (p,) array
            ``r(t)``, the set point of ``y(t)``.
        y_range : (p,) array
            Output range of the start-up excitation (S1's scale).
        u_prev, u_prev2 : (m,) arrays
            ``U(t-1)`` and ``U(t-2)``.
        gain_diag : (k,) array, optional
            The model's ``dY_k/dU_k`` at ``U(t-1)`` (square plants), for S2's sign test.
        """
        opt = self.options
        if self.active:
            return False
        eps = float(np.max(np.abs(r_now - y) / np.maximum(y_range, 1e-12)))        # S1
        du = u_prev - u_prev2
        still = bool(np.all(np.abs(du) <= STILL * self.span))
        on_limit = bool(np.any((u_prev <= self.u_min) | (u_prev >= self.u_max)))
        wrong_sign = False
        if gain_diag is not None and self._y_last is not None and self._du_last is not None:
            k = gain_diag.size
            c = self._du_last[:k] * (y[:k] - self._y_last[:k])
            self._corr = c if self._corr is None else self._corr + c
            wrong_sign = bool(np.any(self._corr * gain_diag < 0))
        self._y_last, self._du_last = np.array(y, float), du
        stuck = still or on_limit or wrong_sign                                      # S2
        if eps <= opt.tolerance or not stuck or eps < PROGRESS * self._eps_ref:
            self._restart_streak()
            if eps > opt.tolerance and stuck:
                self._eps_ref = eps
                self._streak = 1
            return False
        if self._streak == 0:
            self._eps_ref = eps
        self._streak += 1
        if self._streak >= opt.after:                                               # S3
            self.reexcitations += 1
            self.remaining = opt.steps
            self._restart_streak()
            return True
        return False

    def tick(self):
        """One sample of re-excitation done."""
        if self.remaining > 0:
            self.remaining -= 1
