"""The hardware interface a rig implements, and the clocks the loop runs on.

A rig (an I/O card, a microcontroller board, a simulated plant) is a
:class:`HardwareInterface`: it declares its sizes, limits and units in a
:class:`HardwareSpec`, and offers ``open``/``close``, ``read`` (the outputs with a
timestamp) and ``write`` (the inputs, clamped to the limits). ``safe_state`` writes the
declared safe input; the loop calls it on every exit path (normal end, exception,
Ctrl-C, watchdog). A subclass implements four methods::

    class MyCard(HardwareInterface):
        def _open(self): ...                      # open the device
        def _close(self): ...                     # release it
        def _read(self, timeout) -> Reading | None   # None: nothing arrived in time
        def _write(self, u): ...                  # u is already clamped and finite

A rig that can tell that it rejected inputs of the loop counts them in
``rejected_inputs``, and sets ``link_error`` if it refuses the loop altogether; the loop
stops on either (see :mod:`umodel.realtime.loop`).

The loop runs on a :class:`Clock`: :class:`RealClock` (the monotonic clock, sleeping then
spinning for the last microseconds), or :class:`VirtualClock` (time moves only when the
loop waits, so a run against an in-process plant is deterministic).
"""

from __future__ import annotations

import os
import time
from abc import ABC, abstractmethod
from dataclasses import dataclass

import numpy as np

from ..errors import ConfigError, UModelError, numbers

__all__ = ["HardwareSpec", "Reading", "HardwareInterface", "HardwareError", "Clock",
           "RealClock", "VirtualClock", "spec_of_plant", "tighten_timer_slack",
           "request_realtime_priority"]


class HardwareError(UModelError, RuntimeError):
    """The rig failed (cannot open, stopped answering, answered nonsense)."""


@dataclass(frozen=True)
class HardwareSpec:
    """Sizes, limits and units a rig declares."""

    n_outputs: int
    """``p``, number of measured outputs."""
    n_inputs: int
    """``m``, number of actuator inputs."""
    u_min: np.ndarray
    """(m,) lower input limits; every write is clamped to them."""
    u_max: np.ndarray
    """(m,) upper input limits."""
    safe_input: np.ndarray
    """(m,) input written on exit, exception, Ctrl-C and watchdog."""
    output_names: tuple[str, ...] = ()
    input_names: tuple[str, ...] = ()
    output_units: tuple[str, ...] = ()
    input_units: tuple[str, ...] = ()

    def __post_init__(self):
        for name in ("u_min", "u_max", "safe_input"):
            v = np.asarray(getattr(self, name), float).reshape(-1)
            if v.shape != (self.n_inputs,):
                raise ConfigError(f"hardware.{name}", f"expected {numbers(self.n_inputs, 'values')}, "
                                                      f"got {v.size}")
            if not np.all(np.isfinite(v)):
                raise ConfigError(f"hardware.{name}", "expected finite values")
            object.__setattr__(self, name, v)
        if np.any(self.u_min >= self.u_max):
            raise ConfigError("hardware.u_min", "u_min must be < u_max")
        if np.any((self.safe_input < self.u_min) | (self.safe_input > self.u_max)):
            raise ConfigError("hardware.safe_input", "the safe input must lie inside the "
                                                     "limits")
        if not self.output_names:
            object.__setattr__(self, "output_names",
                               tuple(f"y{i + 1}" for i in range(self.n_outputs)))
        if not self.input_names:
            object.__setattr__(self, "input_names",
                               tuple(f"u{i + 1}" for i in range(self.n_inputs)))


def spec_of_plant(plant, safe_input=None) -> HardwareSpec:
    """The spec of a configured plant: its sizes, limits and names; safe = rest input."""
    safe = plant.rest_input() if safe_input is None else safe_input
    return HardwareSpec(plant.p, plant.m, plant.u_min, plant.u_max, safe,
                        plant.output_names_or_default(), plant.input_names_or_default())


@dataclass(frozen=True)
class Reading:
    """One reading of the outputs."""

    y: np.ndarray
    """(p,) measured outputs (may hold NaN: the loop rejects them)."""
    timestamp: float
    """When the rig sampled them, seconds, on the rig's clock."""
    index: int | None = None
    """The rig's sample counter, if it has one (detects stale data: same index twice)."""
    age: float | None = None
    """Seconds between the sampling instant and the reply, if the rig knows."""


class HardwareInterface(ABC):
    """A rig the real-time loop reads and writes. See the module docstring."""

    spec: HardwareSpec

    def __init__(self, spec: HardwareSpec):
        self.spec = spec
        self.is_open = False
        self.last_written = spec.safe_input.copy()
        #: inputs of this loop the rig said it rejected (the loop stops past a threshold)
        self.rejected_inputs = 0
        #: why the rig refuses this loop altogether (the loop stops), or None
        self.link_error: str | None = None

    # ------------------------------------------------------- what a rig implements
    @abstractmethod
    def _open(self) -> None:
        """Acquire the device."""

    @abstractmethod
    def _close(self) -> None:
        """Release the device (after the safe state was written)."""

    @abstractmethod
    def _read(self, timeout: float) -> Reading | None:
        """The latest outputs, waiting at most ``timeout`` seconds; None if none came."""

    @abstractmethod
    def _write(self, u: np.ndarray) -> None:
        """Send the inputs (already clamped, finite, of size m)."""

    # --------------------------------------------------------------- the public side
    def open(self) -> "HardwareInterface":
        if not self.is_open:
            self._open()
            self.is_open = True
        return self

    def close(self) -> None:
        """Write the safe state, then release the device. Safe to call twice."""
        if self.is_open:
            try:
                self.safe_state()
            finally:
                self.is_open = False
                self._close()

    def read(self, timeout: float) -> Reading | None:
        r = self._read(max(0.0, float(timeout)))
        if r is not None and np.shape(r.y) != (self.spec.n_outputs,):
            raise HardwareError(f"the rig returned {np.size(r.y)} outputs, its spec "
                                f"declares {self.spec.n_outputs}")
        return r

    def write(self, u) -> np.ndarray:
        """Clamp ``u`` to the limits (non-finite entries -> safe input) and send it."""
        u = np.asarray(u, float).reshape(-1)
        if u.shape != (self.spec.n_inputs,):
            raise HardwareError(f"{u.size} inputs written, the rig takes "
                                f"{self.spec.n_inputs}")
        u = np.where(np.isfinite(u), u, self.spec.safe_input)
        u = np.clip(u, self.spec.u_min, self.spec.u_max)
        self._write(u)
        self.last_written = u
        return u

    def link_stats(self) -> dict:
        """Counters of the link for the run's summary (a networked rig adds its own)."""
        return {"inputs_rejected": self.rejected_inputs}

    def safe_state(self) -> None:
        """Write the declared safe input."""
        self.write(self.spec.safe_input)

    def __enter__(self):
        return self.open()

    def __exit__(self, *exc):
        self.close()
        return False


# ---------------------------------------------------------------------- clocks
class Clock(ABC):
    """Time source of the loop, in seconds."""

    virtual = False

    @abstractmethod
    def now(self) -> float: ...

    @abstractmethod
    def sleep_until(self, t: float) -> float:
        """Return at (or as soon as possible after) ``t``; returns the time of return."""


@dataclass
class RealClock(Clock):
    """The monotonic clock; sleeps to ``spin_s`` before a deadline, then spins."""

    spin_s: float = 2e-4

    def now(self) -> float:
        return time.perf_counter()

    def sleep_until(self, t: float) -> float:
        now = time.perf_counter()
        rest = t - now - self.spin_s
        if rest > 0:
            time.sleep(rest)
        while True:
            now = time.perf_counter()
            if now >= t:
                return now


@dataclass
class VirtualClock(Clock):
    """Time that moves only when waited on: deterministic runs of the loop."""

    t: float = 0.0
    virtual = True

    def now(self) -> float:
        return self.t

    def sleep_until(self, t: float) -> float:
        self.t = max(self.t, t)
        return self.t

    def advance(self, dt: float) -> None:
        self.t += dt


def tighten_timer_slack(ns: int = 1000) -> bool:
    """Ask Linux to wake this process within ``ns`` of its timers (default slack: 50 us).

    Best effort (``prctl(PR_SET_TIMERSLACK)``); returns whether it worked.
    """
    try:
        import ctypes
        libc = ctypes.CDLL(None, use_errno=True)
        return libc.prctl(29, int(ns), 0, 0, 0) == 0
    except (OSError, AttributeError):
        return False


def request_realtime_priority(priority: int) -> str | None:
    """Run this process under ``SCHED_FIFO`` at ``priority`` (1-99); None if it worked.

    Returns the reason it did not (no permission, not Linux). Threads started afterwards
    inherit the policy. A real-time process that never sleeps can starve the machine: the
    loop sleeps between releases, spinning only ``spin`` seconds before each.
    """
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(int(priority)))
        return None
    except (AttributeError, OSError, ValueError) as exc:
        return str(exc)
