"""The fixed-rate control loop: absolute deadlines, skip on overrun, watchdogs, log.

Release ``k`` is due at ``D_k = t_0 + k T`` (``T = 1 / rate``), computed from ``t_0``
and never from the previous wake-up, so the schedule does not drift. At each release
the loop

1. waits until ``D_k`` (sleep, then spin the last ``spin`` seconds),
2. reads ``y(k)`` from the rig, waiting at most ``read_timeout`` (default ``T / 2``),
3. calls ``controller.step(y, r(k+1))`` -- the same controller object the simulator
   drives -- and writes the returned input (clamped by the rig),
4. appends one row to the log.

**Stale, lost and non-finite readings.** A read that returns nothing in time (lost), a
sample the rig already delivered (stale: its sample index did not advance), or one with
a non-finite value (rejected) is never shown to the controller: the loop calls
``controller.step`` with an all-NaN reading, which every controller of
:mod:`umodel.control` treats as "no measurement": it holds the last input and leaves its
model and its internal state untouched. The last input is written again.

**Missed deadlines: skip, do not queue.** If the work of release ``k`` ends after
``D_{k+1}`` (an overrun), or the loop wakes up more than a period late, the releases
whose time has passed are skipped (the reference moves on with the wall clock) and the
loop continues at the first release still in the future. ``deadline_misses`` counts
every release that did not get its own input in time: overruns plus skipped releases.
If more than ``max_miss_fraction`` of the releases of the first ``check_s`` seconds are
missed, the rate cannot be held at all and the run stops with :class:`RateError`.

**Watchdogs.** If no fresh reading arrives for ``watchdog`` seconds the plant has
stopped answering: the loop stops with :class:`HardwareError`. A watchdog thread writes
the safe input if the loop itself stalls (a controller step stuck for ``watchdog``
seconds) and the loop then stops. Every exit (end, error, Ctrl-C) writes the safe input.

**Phase.** If the rig says how old its sample is (``Reading.age``, as the plant server
does) the releases are placed ``phase * T`` after the rig's sampling instants, so that a
reading is fresh and the input lands before the rig's next sample.

**Jitter** of release ``k`` is ``start_k - D_k``, the lateness of its start.

**The link.** A rig that can tell that it rejected some of the loop's inputs
(``hw.rejected_inputs``, as the plant server does for inputs outside its sequence window)
or that it refuses the loop altogether (``hw.link_error``, a session the plant server no
longer serves) stops the run: past ``max_rejected_inputs`` rejected inputs, or at the
first refusal, the loop is no longer the one driving the plant.

**Virtual time** passes only when the loop waits for a deadline; a read waits for the rig
up to ``read_timeout`` seconds of wall time (half a period by default) and the virtual
clock does not move meanwhile.

**The log** of a run that may be refused for its rate (``CsvLogWriter(provisional=True)``)
is committed to its path once the first ``check_s`` seconds held the rate.
"""

from __future__ import annotations

import gc
import math
import threading
import time
from dataclasses import dataclass, field
from typing import Callable

import numpy as np

from ..errors import ConfigError, UModelError
from .hardware import Clock, HardwareError, HardwareInterface, RealClock
from .log import CsvLogWriter

__all__ = ["LoopOptions", "RealtimeResult", "RateError", "run_loop", "log_columns"]

#: the largest rate the loop accepts at all (a period of 50 us)
MAX_RATE = 20000.0
#: the real-time loop stops when an output exceeds this multiple of (1 + max|r|): tighter
#: than the simulator's DIVERGENCE_FACTOR (umodel.control.imc, 1e6) on purpose, since a
#: real rig whose output has left its range a thousandfold is outside anything it was
#: built for, and the actuators must go to the safe state long before a simulated
#: plant's numbers would overflow
REALTIME_TRIP_FACTOR = 1e3
#: the most releases of one run (the loop keeps two float64 figures per release; about
#: 2.8 hours at 1 kHz)
MAX_SAMPLES = 10_000_000
#: default of LoopOptions.max_rejected_inputs
MAX_REJECTED_INPUTS = 10


class RateError(UModelError, RuntimeError):
    """The loop cannot hold the requested rate."""


@dataclass(frozen=True)
class LoopOptions:
    """Settings of :func:`run_loop`."""

    rate: float
    """Releases per second."""
    samples: int
    """Number of releases (the run lasts ``samples / rate`` seconds)."""
    read_timeout: float | None = None
    """Longest wait for a reading, seconds; default half a period."""
    watchdog: float | None = None
    """No fresh reading (or a stalled loop) this long stops the run; default
    ``max(0.25 s, 25 periods)``."""
    phase: float = 0.2
    """Release offset after the rig's sampling instant, as a fraction of the period."""
    max_miss_fraction: float = 0.9
    """Miss share over the first ``check_s`` seconds above which the rate is refused."""
    check_s: float = 1.0
    startup_timeout: float = 2.0
    """Longest wait for the first reading, seconds."""
    warmup: int = 0
    """Releases left out of the RMSE."""
    live_interval: float = 1.0
    """Seconds between calls of the ``live`` callback."""
    max_rejected_inputs: int = MAX_REJECTED_INPUTS
    """More of the loop's inputs rejected by the rig than this stops the run."""


@dataclass
class RealtimeResult:
    """What a real-time run did."""

    releases: int
    samples: int
    deadline_misses: int
    overruns: int
    skipped: int
    jitter_us: np.ndarray
    compute_us: np.ndarray
    packets_lost: int
    stale_samples: int
    rejected_readings: int
    late_replies: int
    malformed_replies: int
    rmse: list
    diverged: bool
    stop_reason: str | None
    seconds: float
    rate: float
    extra: dict = field(default_factory=dict)

    def summary(self) -> dict:
        def pct(a, q):
            return float(np.percentile(a, q)) if a.size else None
        return {
            "rate_hz": self.rate, "releases": self.releases, "samples": self.samples,
            "deadline_misses": self.deadline_misses,
            "deadline_miss_fraction": (self.deadline_misses / self.releases
                                       if self.releases else None),
            "overruns": self.overruns, "skipped_releases": self.skipped,
            "period_jitter_us_p50": pct(self.jitter_us, 50),
            "period_jitter_us_p99": pct(self.jitter_us, 99),
            "period_jitter_us_max": float(self.jitter_us.max()) if self.jitter_us.size else None,
            "compute_us_p50": pct(self.compute_us, 50),
            "compute_us_p99": pct(self.compute_us, 99),
            "compute_us_max": float(self.compute_us.max()) if self.compute_us.size else None,
            "packets_lost": self.packets_lost, "stale_samples": self.stale_samples,
            "rejected_readings": self.rejected_readings, "late_replies": self.late_replies,
            "malformed_replies": self.malformed_replies,
            "rmse": self.rmse, "diverged": self.diverged, "stop_reason": self.stop_reason,
            "seconds": self.seconds, **self.extra}


def log_columns(spec) -> list[str]:
    """Header of the real-time log of a rig with this spec."""
    y, u = spec.output_names, spec.input_names
    return (["time", "deadline", "release"] + [f"r_{n}" for n in y] + [f"y_{n}" for n in y]
            + [f"u_{n}" for n in u] + [f"ym_{n}" for n in y]
            + ["fresh", "lost", "stale", "rejected", "overrun", "skipped_before",
               "exciting", "singular", "unreachable", "at_limit", "jitter_us", "compute_us"])


class _Watchdog(threading.Thread):
    """Writes the safe input once if the loop does not kick it for ``timeout`` seconds."""

    def __init__(self, hw: HardwareInterface, timeout: float):
        super().__init__(daemon=True, name="umodel-watchdog")
        self.hw, self.timeout = hw, timeout
        self.last = time.monotonic()
        self.fired = False
        self._stop_event = threading.Event()

    def kick(self):
        self.last = time.monotonic()

    def run(self):
        while not self._stop_event.wait(self.timeout / 4):
            if time.monotonic() - self.last > self.timeout and not self.fired:
                self.fired = True
                try:
                    self.hw.safe_state()
                except Exception:  # noqa: BLE001 - best effort from a side thread
                    pass

    def stop(self):
        self._stop_event.set()


def run_loop(hw: HardwareInterface, controller, reference: np.ndarray,
             options: LoopOptions, clock: Clock | None = None,
             log: CsvLogWriter | None = None,
             live: Callable[[dict], None] | None = None) -> RealtimeResult:
    """Drive ``controller`` against the open rig ``hw`` at a fixed rate.

    Parameters
    ----------
    hw : HardwareInterface
        An open rig; the safe input is written on every exit of this function.
    controller
        Any object with ``step(y, r_next) -> (u, info)`` (see :mod:`umodel.control`).
    reference : (samples + 1, p) array
        ``r(k)``; ``r(k+1)`` is handed to the controller at release ``k``, and to a
        controller with reference preview (``preview_length`` N > 0, a receding
        horizon) ``r(k+1..k+N)`` too, through ``set_preview``.
    options : LoopOptions
    clock : Clock, optional
        Default :class:`RealClock`.
    log : CsvLogWriter, optional
        Receives one row per executed sample (columns of :func:`log_columns`).
    live : callable, optional
        Called about every ``options.live_interval`` seconds with running statistics.

    Returns
    -------
    RealtimeResult
        Also when the run stops early; ``stop_reason`` says why (None: it ran to the end).
        A stop for a rig that stopped answering, a stalled loop or divergence is reported
        there; :class:`RateError` is raised.
    """
    clock = clock or RealClock()
    rate, n = float(options.rate), int(options.samples)
    if not (math.isfinite(rate) and 0 < rate <= MAX_RATE):
        raise RateError(f"rate {rate:g} Hz is outside (0, {MAX_RATE:g}] Hz")
    if not 1 <= n <= MAX_SAMPLES:
        raise ConfigError("samples", f"expected 1 to {MAX_SAMPLES} releases, got {n}")
    T = 1.0 / rate
    read_timeout = options.read_timeout if options.read_timeout is not None else 0.5 * T
    watchdog = options.watchdog if options.watchdog is not None else max(0.25, 25 * T)
    spec = hw.spec
    p = spec.n_outputs
    reference = np.asarray(reference, float)
    if len(reference) < n + 1:
        reference = np.vstack([reference, np.repeat(reference[-1:], n + 1 - len(reference), 0)])
    bound = REALTIME_TRIP_FACTOR * (1.0 + float(np.max(np.abs(reference))))
    nan_y = np.full(p, np.nan)
    # a controller with a receding horizon gets the schedule's r(k+1..k+N) at release k,
    # its last row held past the end (as umodel.simulation.simulate gives it)
    preview = int(getattr(controller, "preview_length", 0) or 0)
    ahead = (np.vstack([reference, np.repeat(reference[-1:], preview, 0)]) if preview
             else None)

    jitter = np.empty(n)
    compute = np.empty(n)
    sq = np.zeros(p)
    n_err = 0
    samples = overruns = skipped = stale = lost = rejected = 0
    diverged = False
    stop_reason = None
    dog = None if clock.virtual else _Watchdog(hw, watchdog)
    wall0 = time.perf_counter()
    gc.collect()
    gc.freeze()  # objects alive now are never scanned again: shorter collector pauses
    try:
        first, give_up = None, time.monotonic() + options.startup_timeout
        while first is None and time.monotonic() < give_up:
            first = hw.read(min(0.1, options.startup_timeout))
        if first is None:
            raise HardwareError(f"no reading from the rig within {options.startup_timeout:g} s")
        now = clock.now()
        if clock.virtual:
            t0 = now
        elif first.age is not None and math.isfinite(first.age):
            t0 = now - first.age + options.phase * T
            t0 += math.ceil((now + 0.5 * T - t0) / T) * T
        else:
            t0 = now + T
        last_index = None
        last_fresh = now
        next_live = now + options.live_interval
        check_at = max(1, int(round(options.check_s * rate)))
        checked = False
        if dog is not None:
            dog.start()
        k = 0
        skipped_before = 0
        while k < n:
            deadline = t0 + k * T
            start = clock.sleep_until(deadline)
            late = start - deadline
            if late >= T:  # woke up a whole period late: skip to the current release
                jump = min(int(late // T), n - k)
                k += jump
                skipped += jump
                skipped_before += jump
                if k >= n:
                    break
                deadline = t0 + k * T
                late = start - deadline
            if dog is not None:
                dog.kick()
            reading = hw.read(read_timeout if clock.virtual else
                              min(read_timeout, max(0.0, deadline + 0.9 * T - clock.now())))
            is_lost = reading is None
            is_stale = (not is_lost and reading.index is not None and last_index is not None
                        and reading.index <= last_index)
            is_rej = (not is_lost and not is_stale
                      and not bool(np.all(np.isfinite(reading.y))))
            fresh = not (is_lost or is_stale or is_rej)
            y = reading.y if fresh else nan_y
            c0 = time.perf_counter()
            if preview:
                controller.set_preview(ahead[k + 1:k + 1 + preview])
            u, info = controller.step(y, reference[k + 1])
            c1 = time.perf_counter()
            u = hw.write(u)
            end = clock.now()
            over = end > deadline + T
            jitter[samples] = late * 1e6
            compute[samples] = (c1 - c0) * 1e6
            samples += 1
            overruns += over
            if fresh:
                last_index = reading.index
                last_fresh = end
                if k >= options.warmup:
                    sq += (reference[k] - y) ** 2
                    n_err += 1
            else:
                lost += is_lost
                stale += is_lost or is_stale
                rejected += is_rej
            if log is not None:
                ym = getattr(info, "y_model", None)
                ym = nan_y if ym is None else ym
                log.add([start - t0, deadline - t0, k, *reference[k], *y, *u, *ym,
                         fresh, is_lost, is_stale, is_rej, over, skipped_before,
                         bool(getattr(info, "exciting", False)),
                         bool(getattr(info, "singular", False)),
                         bool(getattr(info, "unreachable", False)),
                         bool(getattr(info, "at_limit", False)), late * 1e6,
                         (c1 - c0) * 1e6])
            skipped_before = 0
            if getattr(controller, "diverged", False) or not np.all(np.isfinite(u)) or (
                    fresh and np.max(np.abs(y)) > bound):
                diverged = True
                stop_reason = f"the loop diverged at release {k}"
                break
            link_error = getattr(hw, "link_error", None)
            n_rejected = getattr(hw, "rejected_inputs", 0)
            if link_error:
                stop_reason = f"{link_error}; safe state requested"
                break
            if n_rejected > options.max_rejected_inputs:
                stop_reason = (f"the rig rejected {n_rejected} of this loop's inputs "
                               f"(more than {options.max_rejected_inputs}): this loop is not "
                               f"the one driving the plant; safe state requested")
                break
            if dog is not None and dog.fired:
                stop_reason = (f"watchdog: the loop stalled for more than {watchdog:g} s; "
                               f"safe state applied")
                break
            if end - last_fresh > watchdog:
                stop_reason = (f"the plant stopped answering: no fresh reading for "
                               f"{end - last_fresh:.3g} s (watchdog {watchdog:g} s); safe "
                               f"state applied")
                break
            k += 1
            if over:  # skip, do not queue: continue at the first release still ahead
                nxt = max(k, math.ceil((end - t0) / T - 1e-9))
                nxt = min(nxt, n)
                skipped += nxt - k
                skipped_before = nxt - k
                k = nxt
            if not checked and k >= check_at:
                checked = True
                missed = overruns + skipped
                if missed > options.max_miss_fraction * k:
                    raise RateError(
                        f"the loop cannot hold {rate:g} Hz: {missed} of the first {k} "
                        f"releases missed their deadline (controller step p50 "
                        f"{np.median(compute[:samples]):.0f} us, period {T * 1e6:.0f} us)")
                commit = getattr(log, "commit", None)
                if commit is not None:
                    commit()   # the rate held: the log now takes its path
            if live is not None and end >= next_live:
                next_live = end + options.live_interval
                live(_live_stats(k, samples, overruns + skipped, jitter[:samples],
                                 compute[:samples], lost, stale, rejected))
    except KeyboardInterrupt:
        stop_reason = "interrupted (Ctrl-C or SIGTERM); safe state applied"
    finally:
        if dog is not None:
            dog.stop()
        gc.unfreeze()
        try:
            hw.safe_state()
        finally:
            if log is not None:
                log.flush()
    releases = samples + skipped
    rmse = [float(v) for v in np.sqrt(sq / n_err)] if n_err else [None] * p
    return RealtimeResult(
        releases=releases, samples=samples, deadline_misses=overruns + skipped,
        overruns=overruns, skipped=skipped, jitter_us=jitter[:samples].copy(),
        compute_us=compute[:samples].copy(), packets_lost=lost, stale_samples=stale,
        rejected_readings=rejected, late_replies=int(getattr(hw, "late", 0)),
        malformed_replies=int(getattr(hw, "malformed", 0)), rmse=rmse, diverged=diverged,
        stop_reason=stop_reason, seconds=time.perf_counter() - wall0, rate=rate,
        extra=hw.link_stats() if hasattr(hw, "link_stats") else {})


def _live_stats(k, samples, missed, jitter, compute, lost, stale, rejected) -> dict:
    return {"release": k, "samples": samples, "deadline_misses": missed,
            "jitter_us_p99": float(np.percentile(jitter, 99)) if jitter.size else 0.0,
            "compute_us_p99": float(np.percentile(compute, 99)) if compute.size else 0.0,
            "packets_lost": lost, "stale_samples": stale, "rejected_readings": rejected}
