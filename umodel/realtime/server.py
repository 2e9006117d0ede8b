"""The plant server: a configured plant in real time over UDP, with fault modes.

**Clock.** The server advances the plant on its own clock, one sample every ``1/rate``
seconds, whatever the client does, as a rig in a hardware-in-the-loop bench does: the
plant does not wait for the controller. Between two ticks it answers every ``READ``
with the latest sample (its index ``k``, the tick time, and the sample's age), and every
``INPUT`` replaces the input the next tick applies. So a client that reads twice in one
period gets the same index twice (stale data), a client that is late misses a sample,
and an input that arrives after a tick acts one sample later: stale and lost data mean
what they mean on a bench. If the server itself falls behind (the machine is busy) it
catches up by applying the held input for every tick that passed.

**Watchdog.** If no ``INPUT`` arrives for ``watchdog`` seconds after the first one, the
server holds the plant's safe (rest) input until inputs come again.

**Faults** apply to ``OUTPUT`` replies only, each drawn independently from ``rng``:
``drop`` (never sent), ``delay_ms`` (sent that much later, for a ``delay_fraction`` share
of replies), ``duplicate`` (sent twice), ``reorder`` (held back and sent after the next
reply), ``nan`` (the outputs replaced by NaN, as a failed sensor would). Malformed
datagrams are counted and ignored; they never stop the server.
"""

from __future__ import annotations

import heapq
import math
import select
import socket
import sys
import time
from dataclasses import dataclass

import numpy as np

from ..errors import ConfigError
from . import packet as pk

__all__ = ["Faults", "PlantServer"]


@dataclass(frozen=True)
class Faults:
    """Fault modes of the plant server (shares of replies, in [0, 1])."""

    drop: float = 0.0
    delay_ms: float = 0.0
    delay_fraction: float = 1.0
    duplicate: float = 0.0
    reorder: float = 0.0
    nan: float = 0.0

    def __post_init__(self):
        for name in ("drop", "delay_fraction", "duplicate", "reorder", "nan"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and 0.0 <= v <= 1.0):
                raise ConfigError(f"--{name.replace('_', '-')}",
                                  f"expected a fraction in [0, 1], got {v}")
        if not (math.isfinite(self.delay_ms) and 0.0 <= self.delay_ms <= 10000.0):
            raise ConfigError("--delay-ms", f"expected 0 <= MS <= 10000, got {self.delay_ms}")


class PlantServer:
    """Serve ``plant`` over UDP at ``rate`` samples per second.

    Parameters
    ----------
    plant : Plant
    host, port : str, int
        Where to bind (port 0: any free port; see :attr:`address`).
    rate : float
        Plant samples per second.
    faults : Faults
    rng : numpy.random.Generator
        Randomness of the faults and of the measurement noise.
    noise_std : (p,) array, optional
        Standard deviation of white measurement noise added to each sample.
    watchdog : float
        Seconds without an input after which the safe input is held.
    """

    def __init__(self, plant, host: str, port: int, rate: float, faults: Faults,
                 rng: np.random.Generator, noise_std=None, watchdog: float = 0.5, log=None):
        if not (math.isfinite(rate) and 0 < rate <= 20000):
            raise ConfigError("--rate", f"expected 0 < HZ <= 20000, got {rate}")
        self.plant, self.rate, self.faults, self.rng = plant, float(rate), faults, rng
        self.noise_std = None if noise_std is None else np.asarray(noise_std, float)
        self.watchdog = float(watchdog)
        self.log = log or (lambda msg: print(f"umodel plant-server: {msg}", file=sys.stderr,
                                             flush=True))
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            self.sock.bind((host, port))
        except (OSError, OverflowError) as exc:
            self.sock.close()
            reason = getattr(exc, "strerror", None) or str(exc)
            raise ConfigError("--address", f"cannot bind udp://{host}:{port}: {reason}")
        self.sock.setblocking(False)
        h, p = self.sock.getsockname()
        self.address = f"udp://{h}:{p}"
        self.safe_input = plant.rest_input()
        self.stats = {k: 0 for k in ("ticks", "late_ticks", "reads", "replies", "dropped",
                                     "delayed", "duplicated", "reordered", "nan_replies",
                                     "malformed", "inputs", "stale_inputs",
                                     "nonfinite_inputs", "watchdog_trips", "hellos")}
        self._last_note = -math.inf

    def close(self):
        self.sock.close()

    # ------------------------------------------------------------------ serving
    def serve(self, duration: float | None = None, should_stop=None) -> dict:
        """Run until ``duration`` seconds passed or ``should_stop()`` is true."""
        T = 1.0 / self.rate
        plant, st = self.plant, self.stats
        self._state = plant.initial_state()
        self._u = self.safe_input.copy()
        self._k = 0
        self._last_useq = None
        self._last_input = None
        self._held = None
        self._safe_held = False
        self._pending: list = []
        self._counter = 0
        now = time.perf_counter()
        end = math.inf if duration is None else now + duration
        self._tick_time = now
        self._sample()
        next_tick = now + T
        try:
            while should_stop is None or not should_stop():
                now = time.perf_counter()
                if now >= end:
                    break
                if now >= next_tick:
                    behind = min(int((now - next_tick) // T) + 1, 100000)
                    st["late_ticks"] += (now - next_tick) > 0.5 * T
                    for _ in range(behind):
                        self._state = plant.step(self._state, self._u)
                        self._k += 1
                    st["ticks"] += behind
                    self._tick_time = next_tick + (behind - 1) * T
                    next_tick += behind * T
                    self._sample()
                    if (self._last_input is not None and now - self._last_input > self.watchdog
                            and not self._safe_held):
                        self._u = self.safe_input.copy()
                        self._safe_held = True
                        st["watchdog_trips"] += 1
                        self.log(f"no input for {self.watchdog:g} s: holding the safe input")
                while self._pending and self._pending[0][0] <= now:
                    _, _, item, addr = heapq.heappop(self._pending)
                    self._send_output(item, addr)
                if self._held is not None and self._held[3] <= now:
                    self._release_held()
                wake = min(next_tick, end, self._pending[0][0] if self._pending else math.inf,
                           self._held[3] if self._held is not None else math.inf)
                ready, _, _ = select.select([self.sock], [], [], max(0.0, wake - now))
                if ready:
                    for _ in range(64):
                        try:
                            data, addr = self.sock.recvfrom(4096)
                        except (BlockingIOError, ConnectionRefusedError):
                            break
                        self._handle(data, addr)
        except KeyboardInterrupt:
            pass
        return dict(st, samples=self._k)

    def _sample(self):
        y = self.plant.output(self._state)
        if self.noise_std is not None:
            y = y + self.rng.standard_normal(y.shape) * self.noise_std
        self._y = y

    def _note(self, msg):
        now = time.monotonic()
        if now - self._last_note > 1.0:
            self._last_note = now
            self.log(msg)

    def _handle(self, data: bytes, addr):
        st, f = self.stats, self.faults
        try:
            pkt = pk.decode(data)
        except pk.PacketError as exc:
            st["malformed"] += 1
            self._note(f"ignored a malformed packet from {addr[0]}:{addr[1]}: {exc}")
            return
        if pkt.kind == pk.HELLO:
            st["hellos"] += 1
            info = [self.plant.p, self.plant.m, self.rate, *self.plant.u_min, *self.plant.u_max]
            self._sendto(pk.encode(pk.INFO, pkt.seq, info, index=self._k,
                                   stamp=time.perf_counter()), addr)
        elif pkt.kind == pk.READ:
            st["reads"] += 1
            item = (pkt.seq, self._y, self._k, self._tick_time)
            rng = self.rng
            if f.drop and rng.random() < f.drop:
                st["dropped"] += 1
                return
            if f.nan and rng.random() < f.nan:
                st["nan_replies"] += 1
                item = (pkt.seq, np.full_like(self._y, np.nan), self._k, self._tick_time)
            copies = 2 if (f.duplicate and rng.random() < f.duplicate) else 1
            st["duplicated"] += copies - 1
            delay = 0.0
            if f.delay_ms and rng.random() < f.delay_fraction:
                delay = f.delay_ms * 1e-3
                st["delayed"] += 1
            if f.reorder and rng.random() < f.reorder and self._held is None:
                st["reordered"] += 1
                # sent after the next reply, or two periods later if none comes
                self._held = (item, addr, copies,
                              time.perf_counter() + delay + 2.0 / self.rate)
                return
            self._schedule(item, addr, delay, copies)
        elif pkt.kind == pk.INPUT:
            if len(pkt.values) != self.plant.m:
                st["malformed"] += 1
                self._note(f"ignored an INPUT with {len(pkt.values)} values (the plant has "
                           f"{self.plant.m} inputs)")
                return
            if self._last_useq is not None and not pk.seq_newer(pkt.seq, self._last_useq):
                st["stale_inputs"] += 1
                return
            self._last_useq = pkt.seq
            u = np.array(pkt.values)
            if not np.all(np.isfinite(u)):
                st["nonfinite_inputs"] += 1
                u = np.where(np.isfinite(u), u, self.safe_input)
            self._u = self.plant.clip(u)
            self._last_input = time.perf_counter()
            self._safe_held = False
            st["inputs"] += 1
        else:
            st["malformed"] += 1
            self._note(f"ignored a {pk.KIND_NAMES[pkt.kind]} packet: clients do not send it")

    def _schedule(self, item, addr, delay, copies):
        now = time.perf_counter()
        for _ in range(copies):
            if delay <= 0:
                self._send_output(item, addr)
            else:
                self._counter += 1
                heapq.heappush(self._pending, (now + delay, self._counter, item, addr))

    def _send_output(self, item, addr):
        """Send a reply, then the reply held back for reordering (it arrives after it)."""
        self._send_now(item, addr)
        self._release_held()

    def _release_held(self):
        if self._held is not None:
            item, addr, copies, _ = self._held
            self._held = None
            for _ in range(copies):
                self._send_now(item, addr)

    def _send_now(self, item, addr):
        seq, y, k, tick = item
        now = time.perf_counter()
        self._sendto(pk.encode(pk.OUTPUT, seq, y, index=k, stamp=tick, age=now - tick), addr)
        self.stats["replies"] += 1

    def _sendto(self, data, addr):
        try:
            self.sock.sendto(data, addr)
        except (BlockingIOError, ConnectionRefusedError, OSError):
            pass
