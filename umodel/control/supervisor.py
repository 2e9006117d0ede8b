"""The supervisor that keeps the adaptation of the U-model controller alive.

An adaptive inverse can lock itself up. When the model's input gain is wrong (of the
wrong sign, or zero where the input sits), the inverse's answer does not move the output
towards the target, the input settles (often on a limit), and a constant input teaches
the estimator nothing: Eq. 17's update needs a regressor that varies. Nothing inside the
loop breaks that circle. The supervisor watches from outside it, and after the start-up
excitation counts, per sample ``t`` (numbered S1-S3 here; the paper has no supervisor):

* the tracking error, in units of the output range seen in the start-up,
  ``epsilon(t) = max_i |r_i(t) - y_i(t)| / y_range_i``;                           (S1)
* whether the loop is pinned: every input either did not move
  (``|U_k(t-1) - U_k(t-2)|`` at most 0.1 % of its range) or sits on the same limit as
  one sample before.                                                              (S2)

A sample with ``epsilon(t) > tolerance`` and a pinned loop extends a streak; the streak
ends when an input moves, when the error falls below the tolerance, or when it falls
below 0.8 of its value at the start of the streak (the loop is making progress: a slow
plant settling with its input on a limit is not locked up). After ``after`` samples
of streak the supervisor intervenes (S3): for ``steps`` samples the input is a random
staircase like the start-up's (levels uniform in the central ``excitation_band`` of the
limits, each held ``excitation_hold`` samples), and the RLS covariance is re-opened to
its initial ``P(0) = p0 I`` (the parameters are kept). Then it hands back to the
inverse. Each intervention is counted (``reexcitations`` in the run's summary).

The levels of the re-excitations come from the controller's generator, drawn in one
call at the first level needed: a pool of :func:`pool_size` levels (those of
:data:`POOL_INTERVENTIONS` interventions), taken in order and from its start again when
it runs out. Drawn in one call, they are the same numbers as drawn one by one, and they
follow the start-up's levels in the generator's stream; so the compiled controller,
which draws every level at construction (:mod:`umodel.fast.layout`), takes the same.

Why only a pinned input counts. An input that moves, even from limit to limit, excites
the estimator, so the loop is not locked up: it is then the inverse that is wrong for the
plant (a non-minimum-phase plant's one-step inverse bangs between the limits), and a
re-excitation only adds a burst of error. Nor is the model's gain sign compared with the
correlation of input moves and the next output moves: on a non-minimum-phase plant the
first response has the sign opposite to the steady state's, so such a test fires on
every undershoot.

**Hand-over to the receding horizon (S4).** A re-excitation mends a model that is wrong;
it cannot mend an inverse that is wrong for the plant. When the one-step inverse (Eq. 7)
keeps an input on a limit while the error persists, even with the input moving, the
plant is one it cannot control: a non-minimum-phase plant, whose one-step inverse drives
the input the wrong way, or a slow one, where it asks for a full step in one sample. The
supervisor keeps, over the last ``handover_window`` closed-loop samples ``t`` whose
input ``U(t-1)`` the inverse chose (not an excitation), whether an input ``U(t-1)`` sat
on a limit or the inverse held its target out of reach (the best-effort input, flag
``unreachable``), and the error ``epsilon(t)`` of (S1). A best-effort input counts as a
limit: it is the model's own limit, the extremum of its polynomial in ``U(t)``. On a
plant with dead time, whose output does not answer ``U(t)`` at the next sample, the
one-step inverse sits there with the error persisting, its input nearly constant but
not pinned (the Hammerstein plant with two samples of dead time of
``tests/test_handover_lags.py``, seed 0: over samples 50-100 and 200-300 the input
stayed within 1.5% of its range and the target was out of reach on 96-100% of them). A
sample of a pinned loop (S2) enters only when the error has grown by more than
``tolerance`` since the loop was pinned: an input resting on the limit nearest a target
out of reach brings the output towards it (the error shrinks, and S3 is the remedy),
where a one-step inverse that drove the input the wrong way into the limit takes the
output away (probing, ``probe_after``, moves a resting input, so with it on a target out
of reach can hand over). A pinned sample also enters when the target is out of reach
with every input inside its limits and the error has not fallen below ``PROGRESS`` of
its value when the loop was pinned: the input rests at an extremum of the model's
polynomial, not of the plant's range, and the output does not follow. S3 does not see
that loop when the best-effort input moves in its last digits (a fraction of a percent
of its range, now and then, as the estimate drifts): each move ends its streak. On a
plant whose one-step model has a false extremum (a pH neutralisation's titration
curve, an integrating level at low signal-to-noise, a dead zone) the run otherwise held
the error for hundreds of samples (docs/results-literature.md, "A best-effort input
held inside the limits"). When the window is full, at least half of its samples have an
input on a limit (or out of reach) and its mean error exceeds ``tolerance``, the
controller hands over, once and for the rest of the run, to the receding-horizon
controller of :mod:`umodel.control.horizon` with ``N = handover`` and
the move weight :data:`HANDOVER_MOVE_WEIGHT` (``handover = 0``: never). It hands over
the same way, whatever the error, when the inverse chatters: the window's mean of
``max_k |U_k(t-1) - U_k(t-2)| / (u_max,k - u_min,k)`` exceeds ``handover_chatter`` (S5)
(a slow plant, whose one-step inverse asks for most of the input range each sample to
correct an error that noise renews; ``benchmarks/chatter_windows.py``: the largest mean
over 100 samples is at most 0.071 on the heat exchanger and 0.267 on np3-cubic, runs
that track, against 0.38-0.86 on the loops S5 hands over: docs/results-literature.md).
Only an RLS
controller hands over (:func:`umodel.control.imc.hands_over`): the LMS and NLMS loops
are those whose rates the paper bounds (Eq. 28, Eq. 36) for the IMC loop with the
one-step inverse, and a horizon is not that loop; on the heat exchanger with NLMS, a
loop that never tracks (docs/sweeps.md), the window's test is met on most runs, and the
horizon adds divergences within the Eq. 28 bound. (A test that the model predict well,
its prediction error over the window small against the tracking error, would not tell
those loops from a noisy non-minimum-phase plant: output noise is in the prediction
error too.) On the project's benchmarks the windows that qualify on tracking runs have a
mean error of at most 0.03 (the heat exchanger, seeds 0-19) against 0.1-2.6 where the
one-step inverse fails (docs/results-literature.md). :class:`HandoverWatch` holds the
window; :func:`handover_at` finds the same sample in a recorded run (the compiled
engine runs such a run again with the hand-over at that sample: :mod:`umodel.engine`).

**The model the horizon plans with (S6).** The horizon predicts ``N`` samples ahead with
the model, and a model whose memory of past inputs is shorter than the plant's cannot
plan through it: a plant with dead time, whose output first answers ``U(t)`` some samples
later, or a non-minimum-phase response that two past outputs do not carry. The data of a
failed one-step loop, which moved its inputs from limit to limit, show that memory
better than the start-up does. So at the hand-over the input lags of an ARX ``A_0`` are
chosen again, from the model's own up to ``handover_lags``, by the held-out one-step
prediction error of (T1) of :mod:`umodel.control.structure`
(:func:`~umodel.control.structure.grow_input_lags`) on the last :data:`HANDOVER_DATA`
samples (those after the last rejected reading; :func:`handover_data`). A longer memory
replaces the model's only when its error is below ``1 - HANDOVER_GUARD`` times the
model's (T2, with a looser guard than the start-up's: the one-step loop has failed). The
estimator is then replayed over those samples with the chosen model
(:func:`~umodel.control.structure.replay`), the horizon plans with it, and the run's
summary says so (``structure``). On the dead-time plants of ``benchmarks/dead_time.py``
and on vdv-cstr and wiener (docs/results-literature.md) the plan then tracks where the
configured model's did not.

The logic is :func:`supervisor_observe`, a function of float arrays (the state is
``[streak, eps_ref, remaining, reexcitations]``), so that it can be compiled with the
rest of the step; :class:`Supervisor` holds that state for the Python controller.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass

import numpy as np

from ..params import MAX_LAGS, check_fields, param

__all__ = ["SupervisorOptions", "Supervisor", "supervisor_observe", "supervisor_state",
           "pool_size", "HandoverWatch", "handover_at", "output_range", "tracking_error",
           "is_pinned", "input_move", "handover_data", "HandoverData", "STILL", "PROGRESS", "CHATTER",
           "POOL_INTERVENTIONS", "HANDOVER_MOVE_WEIGHT", "HANDOVER_GUARD", "HANDOVER_DATA"]

#: an input counts as not moving when it moved at most this fraction of its range
STILL = 1e-3
#: a streak ends when the error falls below this fraction of its value at the start
PROGRESS = 0.8
#: the pool of re-excitation levels holds the levels of this many interventions
POOL_INTERVENTIONS = 32
#: (S5) the one-step inverse chatters: its inputs move by more than this fraction of
#: their range a sample, on average over the hand-over window
CHATTER = 0.35
#: ``lambda`` of (H1) for the horizon the supervisor hands over to (S4): the value of
#: the horizon rows of docs/results-literature.md
HANDOVER_MOVE_WEIGHT = 0.01
#: (S6) a longer input memory replaces the model's at the hand-over only when its held-out
#: prediction error is below ``1 - HANDOVER_GUARD`` times the model's (T2 of
#: :mod:`umodel.control.structure`, with a looser guard: the one-step loop has failed)
HANDOVER_GUARD = 0.1
#: (S6) the closed-loop samples, the last ones before the hand-over, its choice is made on
HANDOVER_DATA = 2000

# the supervisor's state vector
_STREAK, _EPS_REF, _REMAINING, _COUNT = range(4)


def output_range(lo, hi) -> np.ndarray:
    """S1's scale: the output range ``hi - lo`` seen in the start-up, 1 where it is not a
    positive number."""
    rng = np.asarray(hi, float) - np.asarray(lo, float)
    return np.where(np.isfinite(rng) & (rng > 0), rng, 1.0)


def tracking_error(y, r_now, y_range):
    """``epsilon(t)`` of (S1), over the last axis (one sample, or one row per sample)."""
    return np.max(np.abs(r_now - y) / np.maximum(y_range, 1e-12), axis=-1)


def is_pinned(u_prev, u_prev2, u_min, u_max):
    """(S2) over the last axis: every input did not move or stayed on one limit."""
    still = np.abs(u_prev - u_prev2) <= STILL * (u_max - u_min)
    same_limit = (((u_prev <= u_min) & (u_prev2 <= u_min))
                  | ((u_prev >= u_max) & (u_prev2 >= u_max)))
    return np.all(still | same_limit, axis=-1)


def input_move(u_prev, u_prev2, u_min, u_max):
    """(S5) over the last axis: the largest move ``|U_k(t-1) - U_k(t-2)|`` of an input,
    as a fraction of its range."""
    return np.max(np.abs(u_prev - u_prev2) / (u_max - u_min), axis=-1)


def supervisor_state() -> np.ndarray:
    """The state of a fresh supervisor: ``[streak, eps_ref, remaining, reexcitations]``."""
    return np.array([0.0, np.inf, 0.0, 0.0])


def supervisor_observe(state, y, r_now, y_range, u_prev, u_prev2, u_min, u_max,
                       after, tolerance, steps) -> bool:
    """One sample of S1-S3 on the state vector (updated in place); whether to start a
    re-excitation now.

    Parameters
    ----------
    state : (4,) float array
        :func:`supervisor_state`.
    y, r_now : (p,) arrays
        ``y(t)`` and its set point ``r(t)``.
    y_range : (p,) array
        Output range of the start-up (S1's scale).
    u_prev, u_prev2 : (m,) arrays
        ``U(t-1)``, ``U(t-2)``.
    u_min, u_max : (m,) arrays
    after, tolerance, steps
        :class:`SupervisorOptions`.
    """
    if state[_REMAINING] > 0:
        return False
    eps = float(tracking_error(y, r_now, y_range))                                   # S1
    pinned = bool(is_pinned(u_prev, u_prev2, u_min, u_max))                           # S2
    if eps <= tolerance or not pinned or eps < PROGRESS * state[_EPS_REF]:
        state[_STREAK], state[_EPS_REF] = 0.0, np.inf
        if eps > tolerance and pinned:
            state[_STREAK], state[_EPS_REF] = 1.0, eps
        return False
    if state[_STREAK] == 0:
        state[_EPS_REF] = eps
    state[_STREAK] += 1
    if state[_STREAK] >= after:                                                     # S3
        state[_COUNT] += 1
        state[_REMAINING] = steps
        state[_STREAK], state[_EPS_REF] = 0.0, np.inf
        return True
    return False


@dataclass(frozen=True)
class SupervisorOptions:
    """Settings of the supervisor (``[controller] supervisor`` etc.)."""

    enabled: bool = param(True, doc="watch the loop and re-excite it when it is locked up "
                          "(S1-S3)")
    after: int = param(50, doc="samples of persisting error with a stuck loop before an "
                       "intervention", min=1, max=1_000_000)
    tolerance: float = param(0.1, doc="error that persists, as a fraction of the output "
                             "range of the start-up", min=0.0, strict_min=True)
    steps: int = param(40, doc="samples of re-excitation per intervention", min=1,
                       max=1_000_000)
    handover: int = param(30, doc="`N` of the receding horizon the controller hands over "
                          "to when the one-step inverse keeps an input on a limit with "
                          "the error persisting (S4) or chatters (S5; with RLS only); "
                          "0: never",
                          min=0, max=1000)
    handover_window: int = param(100, doc="closed-loop samples the hand-over tests (S4, "
                                 "S5) look back over", min=2, max=1_000_000)
    handover_chatter: float = param(CHATTER, doc="mean input move over the hand-over "
                                    "window, as a fraction of the input range a sample, "
                                    "above which the one-step inverse chatters and the "
                                    "controller hands over (S5); 0: never", min=0.0)
    handover_unreachable: bool = param(True, doc="the hand-over test (S4) counts a sample "
                                       "whose target the one-step inverse held out of "
                                       "reach (its best-effort input) as one on a limit")
    handover_held: bool = param(True, doc="the hand-over test (S4) counts a pinned sample "
                                "whose target is out of reach with every input inside its "
                                "limits (the model's extremum) while the error has not "
                                "fallen below 0.8 of its value when the loop was pinned")
    handover_lags: int = param(12, doc="input lags the model's ARX `A_0` may grow to at "
                               "the hand-over, chosen from the run's data by held-out "
                               "prediction error (S6); at most the model's own: never",
                               min=0, max=MAX_LAGS)

    def __post_init__(self):
        check_fields(self)


def pool_size(options: SupervisorOptions, hold: int) -> int:
    """Levels in the pool of re-excitation levels: ``POOL_INTERVENTIONS`` interventions
    of ``ceil(steps / hold)`` levels (an intervention of ``steps`` samples changes level
    at most that often, each level held ``hold`` samples)."""
    return POOL_INTERVENTIONS * -(-int(options.steps) // int(hold))


class Supervisor:
    """State of the supervisor of one controller (S1-S3, :func:`supervisor_observe`).

    Parameters
    ----------
    options : SupervisorOptions
    u_min, u_max : (m,) arrays
    """

    def __init__(self, options: SupervisorOptions, u_min, u_max):
        self.options = options
        self.u_min = np.asarray(u_min, float)
        self.u_max = np.asarray(u_max, float)
        self.state = supervisor_state()
        self._pool = None
        self._drawn = 0

    def level(self, rng: np.random.Generator, low, high, hold: int) -> np.ndarray:
        """The next level of the re-excitation staircase, uniform in ``[low, high)``
        (the pool of the module doc, drawn from ``rng`` at its first use)."""
        if self._pool is None:
            k = pool_size(self.options, hold)
            self._pool = rng.uniform(low, high, size=(k, np.size(low)))
        lev = self._pool[self._drawn % self._pool.shape[0]].copy()
        self._drawn += 1
        return lev

    @property
    def reexcitations(self) -> int:
        return int(self.state[_COUNT])

    @property
    def remaining(self) -> int:
        return int(self.state[_REMAINING])

    @property
    def active(self) -> bool:
        """Re-exciting now."""
        return self.state[_REMAINING] > 0

    def observe(self, y, r_now, y_range, u_prev, u_prev2) -> bool:
        """Take the sample ``t`` (closed loop) and say whether to start re-exciting
        (:func:`supervisor_observe`)."""
        o = self.options
        return supervisor_observe(self.state, np.asarray(y, float),
                                  np.asarray(r_now, float), np.asarray(y_range, float),
                                  np.asarray(u_prev, float), np.asarray(u_prev2, float),
                                  self.u_min, self.u_max, o.after, o.tolerance, o.steps)

    def tick(self):
        """One sample of re-excitation done."""
        if self.state[_REMAINING] > 0:
            self.state[_REMAINING] -= 1


class HandoverWatch:
    """The window of the hand-over tests (S4, S5): per closed-loop sample, whether an
    input sat on a limit, the error of (S1) and the largest input move (S5).

    Parameters
    ----------
    window : int
        ``handover_window``.
    tolerance : float
        The supervisor's ``tolerance``.
    u_min, u_max : (m,) arrays
    chatter : float
        ``handover_chatter`` (S5; 0: S5 off).
    unreachable, held : bool
        ``handover_unreachable``, ``handover_held`` (S4).
    """

    def __init__(self, window: int, tolerance: float, u_min, u_max,
                 chatter: float = CHATTER, unreachable: bool = True, held: bool = True):
        self.window = int(window)
        self.tolerance = float(tolerance)
        self.chatter = float(chatter)
        self.count_unreachable = bool(unreachable)
        self.count_held = bool(held) and self.count_unreachable
        self.u_min = np.asarray(u_min, float)
        self.u_max = np.asarray(u_max, float)
        # (the window in Python floats: a sample's test costs a few microseconds, so that
        # the compiled controller can run it live, umodel.fast.FastIMC)
        self._lo, self._hi = self.u_min.tolist(), self.u_max.tolist()
        self._span = (self.u_max - self.u_min).tolist()
        self._still = (STILL * (self.u_max - self.u_min)).tolist()
        self._on = [False] * self.window
        self._count = 0
        self._eps = [0.0] * self.window
        self._move = [0.0] * self.window
        self._n = 0
        self._pinned_eps = None       # the error when the loop was last pinned (S2)

    @classmethod
    def of(cls, options: SupervisorOptions, u_min, u_max) -> "HandoverWatch":
        """The watch of a controller with these supervisor ``options``."""
        return cls(options.handover_window, options.tolerance, u_min, u_max,
                   options.handover_chatter, options.handover_unreachable,
                   options.handover_held)

    def pause(self) -> None:
        """A sample left out (its input was an excitation): a pinned streak ends."""
        self._pinned_eps = None

    def observe(self, y, r_now, y_range, u_prev, u_prev2, unreachable=False) -> bool:
        """Take the closed-loop sample ``t`` (``y(t)``, its set point ``r(t)``, the inputs
        ``U(t-1)``, which the inverse chose, ``U(t-2)``, and whether that inverse held
        ``U(t-1)``'s target out of reach); whether to hand over now.
        The window's error is summed by ``math.fsum``, exactly, so that the sum does not
        depend on the order of the samples (:func:`handover_at` sums them in another).
        The same operations as :func:`tracking_error`, :func:`is_pinned` and
        :func:`input_move`, on Python floats."""
        y, r, g = _floats(y), _floats(r_now), _floats(y_range)
        u1, u2 = _floats(u_prev), _floats(u_prev2)
        lo, hi = self._lo, self._hi
        terms = [abs(ri - yi) / max(gi, 1e-12) for yi, ri, gi in zip(y, r, g)]
        eps = math.nan if any(e != e for e in terms) else max(terms)               # S1
        pinned = all(abs(a - b) <= st or (a <= l and b <= l) or (a >= h and b >= h)
                     for a, b, st, l, h in zip(u1, u2, self._still, lo, hi))        # S2
        unreached = self.count_unreachable and bool(unreachable)
        limit = any(a <= l or a >= h for a, l, h in zip(u1, lo, hi))
        if pinned:
            if self._pinned_eps is None:
                self._pinned_eps = eps
            if eps <= self._pinned_eps + self.tolerance and not (
                    self.count_held and unreached and not limit
                    and eps >= PROGRESS * self._pinned_eps):
                return False
        else:
            self._pinned_eps = None
        k = self._n % self.window
        on = limit or unreached
        self._count += int(on) - int(self._on[k])
        self._on[k] = on
        self._eps[k] = eps
        self._move[k] = max(abs(a - b) / sp for a, b, sp in zip(u1, u2, self._span))  # S5
        self._n += 1
        if self._n < self.window:
            return False
        return ((2 * self._count >= self.window
                 and math.fsum(self._eps) > self.tolerance * self.window)           # S4
                or (self.chatter > 0
                    and math.fsum(self._move) > self.chatter * self.window))        # S5


def _floats(x) -> list:
    """``x`` (a number or a vector) as a list of Python floats."""
    return np.asarray(x, float).reshape(-1).tolist()


class HandoverData:
    """The samples S6 chooses the input lags on, kept as a controller runs: the last
    :data:`HANDOVER_DATA` outputs ``y(t)`` and inputs ``U(t)``, with the input before
    the first of them, restarted after a rejected reading (the same samples as
    :func:`handover_data` takes from a recorded run)."""

    def __init__(self, u_rest):
        self._y = deque(maxlen=HANDOVER_DATA + 1)
        self._u = deque([np.array(u_rest, float)], maxlen=HANDOVER_DATA + 1)

    def add_output(self, y) -> None:
        """``y(t)``, a reading the controller took."""
        self._y.append(np.array(y, float))

    def add_input(self, u) -> None:
        """``U(t)``, the input the controller chose after it."""
        self._u.append(np.array(u, float))

    def restart(self, u) -> None:
        """A rejected reading: the samples start after it, ``u`` (the input it held)
        the one before them."""
        self._y.clear()
        self._u.clear()
        self._u.append(np.array(u, float))

    def window(self, p: int, m: int):
        """``(Y, U, u_before)`` as :func:`handover_data` gives them at this sample."""
        u = list(self._u)
        return (np.array(self._y).reshape(-1, p), np.array(u[1:]).reshape(-1, m), u[0])


def handover_data(outputs, inputs, rejected, at: int, u_rest):
    """The data (S6) chooses the input lags on at a hand-over at sample ``at`` of a recorded
    run: ``(Y, U, u_before)`` with ``Y`` the measured ``y(t0..at)``, ``U`` the inputs
    ``U(t0..at-1)`` and ``u_before`` the input before ``t0`` (``u_rest``, the controller's
    input before the run, when ``t0 = 0``); ``t0`` is the later of ``at - HANDOVER_DATA``
    and the sample after the last rejected reading before ``at``. The Python controller
    keeps the same samples as it runs (:meth:`umodel.control.imc.UModelIMC.step`)."""
    rej = np.flatnonzero(np.asarray(rejected, bool)[:at])
    t0 = max(0, at - HANDOVER_DATA, int(rej[-1]) + 1 if rej.size else 0)
    U = np.asarray(inputs, float)
    before = U[t0 - 1] if t0 > 0 else np.asarray(u_rest, float)
    return (np.array(np.asarray(outputs, float)[t0:at + 1]), np.array(U[t0:at]),
            np.array(before))


def handover_at(options: SupervisorOptions, outputs, inputs, reference, exciting, rejected,
                n_excitation: int, u_min, u_max, end: int | None = None,
                unreachable=None) -> int | None:
    """The sample at which a controller with these supervisor ``options`` hands over
    (S4 or S5) in a recorded run, or ``None``; only for a controller that may hand over at all
    (:func:`umodel.control.imc.hands_over`, which the caller checks: this function
    looks at the options and the record alone).

    ``outputs`` (steps, p) are the measured ``y(t)``, ``inputs`` (steps, m) the inputs
    ``U(t)``, ``reference`` (>= steps, p) ``r(t)``, ``exciting``, ``rejected`` and
    ``unreachable`` (steps,) the flags of those names (``unreachable`` None: none; a
    rejected sample holds the input and leaves the controller's ``U(t-1)``, ``U(t-2)``
    alone); the samples from ``end`` on are not looked at (the controller left the loop).

    :class:`HandoverWatch`'s test on every sample at once (a compiled run is searched
    after every run of a sweep): the same values of (S1), (S2) and the pinned streaks,
    the window's count of samples on a limit, and its error summed by ``math.fsum`` where
    a running sum says the window may exceed the tolerance, so it finds the same sample.
    """
    if not options.enabled or options.handover <= 0:
        return None
    Y = np.asarray(outputs, float)
    U = np.asarray(inputs, float)
    R = np.asarray(reference, float)
    ex = np.asarray(exciting, bool)
    rej = np.asarray(rejected, bool)
    lo, hi = np.asarray(u_min, float), np.asarray(u_max, float)
    steps = Y.shape[0] if end is None else min(int(end), Y.shape[0])
    n0 = int(n_excitation)
    if steps <= n0:
        return None
    start = np.where(rej[:n0, None], np.nan, Y[:n0])
    y_range = output_range(np.fmin.reduce(start, axis=0), np.fmax.reduce(start, axis=0))
    # the samples the controller stepped normally; at the k-th of them its U(t-1), U(t-2)
    # are the inputs of the (k-1)-th and (k-2)-th
    normal = np.flatnonzero(~rej[:steps])
    k = np.arange(2, normal.size)
    k = k[normal[k] >= max(n0, 1)]
    paused = ex[normal[k] - 1]                 # the previous input was an excitation
    seq = np.flatnonzero(~paused)              # the samples the watch observes
    ko = k[seq]
    t = normal[ko]
    u1, u2 = U[normal[ko - 1]], U[normal[ko - 2]]
    eps = tracking_error(Y[t], R[t], y_range)                                        # S1
    pin = is_pinned(u1, u2, lo, hi)                                                  # S2
    # a pinned streak starts at a pinned sample after an unpinned one or a pause; its
    # samples enter when the error grew by more than the tolerance since its start
    fresh = np.ones(t.size, bool)
    fresh[1:] = ~pin[:-1] | (np.diff(seq) > 1)
    first = np.maximum.accumulate(np.where(pin & fresh, np.arange(t.size), 0))
    unr = (np.zeros(Y.shape[0], bool) if unreachable is None
           or not options.handover_unreachable else np.asarray(unreachable, bool))
    unreached = unr[normal[ko - 1]]
    limit = np.any((u1 <= lo) | (u1 >= hi), axis=1)
    held = unreached & ~limit & (eps >= PROGRESS * eps[first]) if options.handover_held \
        else np.zeros(t.size, bool)
    enter = ~pin | (eps > eps[first] + options.tolerance) | held
    on = (limit | unreached)[enter]
    move = input_move(u1, u2, lo, hi)[enter]                                         # S5
    eps, t = eps[enter], t[enter]
    W = int(options.handover_window)
    if t.size < W:
        return None

    def windows(x):
        c = np.cumsum(x)
        return c[W - 1:] - np.concatenate([[0], c[:-W]]), 1e-9 * (1.0 + abs(c[-1]))
    count, _ = windows(on)
    err, slack_e = windows(eps)              # slack: beyond the running sums' rounding
    moved, slack_m = windows(move)
    limit = options.tolerance * W
    chatter = options.handover_chatter * W if options.handover_chatter > 0 else np.inf
    for j in np.flatnonzero(((2 * count >= W) & (err > limit - slack_e))
                            | (moved > chatter - slack_m)):
        if (2 * count[j] >= W and math.fsum(eps[j:j + W]) > limit) or \
                math.fsum(move[j:j + W]) > chatter:
            return int(t[j + W - 1])
    return None
