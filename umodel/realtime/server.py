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

**Sessions.** The server serves one client at a time. A ``HELLO`` opens a session bound
to the address it came from and to the client's nonce; the server grants it a random
64-bit session number (in ``INFO``). From then on only ``READ``/``INPUT``/``BYE`` packets
from that address carrying that session and nonce are served; an ``INPUT`` is applied only
if its sequence number is 1 to :data:`SEQ_WINDOW` ahead of the last applied one (a
replayed, repeated or far-ahead number is rejected and counted in the session's
``inputs_rejected``, which every ``OUTPUT`` reports to the client). Every other packet is
refused and counted (``malformed``, ``unauthenticated``, ``foreign``); a refused ``READ``
or ``HELLO`` gets a ``REFUSE`` reply saying why. A second ``HELLO`` is refused (``BUSY``)
while the session is live: until its ``BYE``, or until ``session_timeout`` seconds pass
without a packet from it. With a ``key`` every packet must carry a valid MAC under it.
"""

from __future__ import annotations

import heapq
import math
import secrets
import select
import socket
import sys
import time
from dataclasses import dataclass

import numpy as np

from ..errors import ConfigError
from . import packet as pk

__all__ = ["Faults", "PlantServer", "SEQ_WINDOW", "SESSION_TIMEOUT"]

#: an INPUT is applied only if its seq is 1 to SEQ_WINDOW ahead of the last applied one
SEQ_WINDOW = 4096
#: seconds without a packet from a session after which another HELLO may take its place
SESSION_TIMEOUT = 5.0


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


@dataclass
class _Session:
    """The one client the server serves."""

    addr: tuple
    nonce: int
    token: int
    last_seen: float
    refused_before: int
    last_useq: int = 0
    accepted: int = 0
    rejected: int = 0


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
    key : bytes, optional
        Shared key: every packet must carry a valid MAC under it (see
        :mod:`umodel.realtime.packet`). Required by the command line off loopback.
    session_timeout : float
        Seconds without a packet from the session after which a new HELLO may replace it.
    """

    def __init__(self, plant, host: str, port: int, rate: float, faults: Faults,
                 rng: np.random.Generator, noise_std=None, watchdog: float = 0.5, log=None,
                 key: bytes | None = None, session_timeout: float = SESSION_TIMEOUT):
        if not (math.isfinite(rate) and 0 < rate <= 20000):
            raise ConfigError("--rate", f"expected 0 < HZ <= 20000, got {rate}")
        self.plant, self.rate, self.faults, self.rng = plant, float(rate), faults, rng
        self.noise_std = None if noise_std is None else np.asarray(noise_std, float)
        self.watchdog = float(watchdog)
        self.key = key or None
        self.session_timeout = float(session_timeout)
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
                                     "malformed", "unauthenticated", "foreign", "refused",
                                     "inputs", "rejected_inputs", "nonfinite_inputs",
                                     "watchdog_trips", "hellos", "sessions", "byes")}
        self._last_note = -math.inf
        self.session: _Session | None = None

    def close(self):
        self.sock.close()

    # ------------------------------------------------------------------ serving
    def start(self):
        """Put the plant at its initial state, holding the safe input (done by ``serve``)."""
        self._state = self.plant.initial_state()
        self._u = self.safe_input.copy()
        self._k = 0
        self._last_input = None
        self._held = None
        self._safe_held = False
        self._pending: list = []
        self._counter = 0
        self._tick_time = time.perf_counter()
        self._sample()

    def serve(self, duration: float | None = None, should_stop=None) -> dict:
        """Run until ``duration`` seconds passed or ``should_stop()`` is true."""
        T = 1.0 / self.rate
        plant, st = self.plant, self.stats
        self.start()
        now = self._tick_time
        end = math.inf if duration is None else now + duration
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
        finally:
            plant.release(self._state)      # an FMU's instance is freed on every exit path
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

    def _refuse(self, counter: str, msg: str):
        self.stats[counter] += 1
        self.stats["refused"] += 1
        self._note(msg)

    def _reply_refuse(self, pkt, addr, code: int):
        self._sendto(pk.encode(pk.REFUSE, pkt.seq, [code], session=pkt.session,
                               nonce=pkt.nonce, stamp=time.perf_counter(), key=self.key),
                     addr)

    def _handle(self, data: bytes, addr):
        """One datagram from ``addr``: served if it belongs to the session, else refused."""
        st = self.stats
        where = f"{addr[0]}:{addr[1]}"
        try:
            pkt = pk.decode(data, self.key)
        except pk.PacketError as exc:
            self._refuse("malformed", f"refused a malformed packet from {where}: {exc}")
            return
        name = pk.KIND_NAMES[pkt.kind]
        if pkt.kind not in (pk.HELLO, pk.READ, pk.INPUT, pk.BYE):
            self._refuse("malformed", f"refused a {name} packet from {where}: clients do "
                                      f"not send it")
            return
        if self.key is not None and not pkt.authentic:
            why = "a wrong MAC" if pkt.signed else "no MAC"
            self._refuse("unauthenticated", f"refused a {name} from {where} with {why}")
            if pkt.kind in (pk.HELLO, pk.READ):
                self._reply_refuse(pkt, addr, pk.BAD_MAC if pkt.signed else pk.KEY_REQUIRED)
            return
        if self.key is None and pkt.signed:
            self._refuse("unauthenticated", f"refused a {name} from {where} with a MAC: "
                                            f"this server has no key")
            if pkt.kind in (pk.HELLO, pk.READ):
                self._reply_refuse(pkt, addr, pk.NO_KEY)
            return
        now = time.perf_counter()
        s = self.session
        if pkt.kind == pk.HELLO:
            self._hello(pkt, addr, now)
            return
        if (s is None or addr != s.addr or pkt.session != s.token
                or pkt.nonce != s.nonce):
            self._refuse("foreign", f"refused a {name} from {where}: not of the current "
                                    f"session")
            if pkt.kind == pk.READ:
                self._reply_refuse(pkt, addr, pk.NO_SESSION)
            return
        s.last_seen = now
        if pkt.kind == pk.READ:
            self._read(pkt, addr, s)
        elif pkt.kind == pk.INPUT:
            self._input(pkt, s, now)
        else:
            st["byes"] += 1
            self.session = None
            self.log(f"session from {where} ended")

    def _hello(self, pkt, addr, now):
        st, s = self.stats, self.session
        st["hellos"] += 1
        where = f"{addr[0]}:{addr[1]}"
        if s is not None and (addr, pkt.nonce) == (s.addr, s.nonce):
            s.last_seen = now            # the client repeated its HELLO: the same answer
        elif s is not None and now - s.last_seen <= self.session_timeout:
            self._refuse("foreign", f"refused a HELLO from {where}: serving "
                                    f"{s.addr[0]}:{s.addr[1]}")
            self._reply_refuse(pkt, addr, pk.BUSY)
            return
        else:
            token = secrets.randbits(64) or 1
            s = self.session = _Session(addr, pkt.nonce, token, now, st["refused"])
            st["sessions"] += 1
            self.log(f"session from {where} opened")
        info = [self.plant.p, self.plant.m, self.rate, *self.plant.u_min, *self.plant.u_max]
        self._sendto(pk.encode(pk.INFO, pkt.seq, info, index=self._k, stamp=now,
                               session=s.token, nonce=s.nonce, key=self.key), addr)

    def _input(self, pkt, s, now):
        st = self.stats
        if len(pkt.values) != self.plant.m:
            s.rejected += 1
            st["rejected_inputs"] += 1
            self._note(f"rejected an INPUT with {len(pkt.values)} values (the plant has "
                       f"{self.plant.m} inputs)")
            return
        ahead = pk.seq_ahead(pkt.seq, s.last_useq)
        if not 0 < ahead <= SEQ_WINDOW:
            s.rejected += 1
            st["rejected_inputs"] += 1
            self._note(f"rejected an INPUT with seq {pkt.seq}: not 1 to {SEQ_WINDOW} ahead "
                       f"of the last applied one ({s.last_useq})")
            return
        s.last_useq = pkt.seq
        s.accepted += 1
        u = np.array(pkt.values)
        if not np.all(np.isfinite(u)):
            st["nonfinite_inputs"] += 1
            u = np.where(np.isfinite(u), u, self.safe_input)
        self._u = self.plant.clip(u)
        self._last_input = now
        self._safe_held = False
        st["inputs"] += 1

    def _read(self, pkt, addr, s):
        st, f, rng = self.stats, self.faults, self.rng
        st["reads"] += 1
        item = (pkt.seq, self._y, self._k, self._tick_time, s)
        if f.drop and rng.random() < f.drop:
            st["dropped"] += 1
            return
        if f.nan and rng.random() < f.nan:
            st["nan_replies"] += 1
            item = (pkt.seq, np.full_like(self._y, np.nan), self._k, self._tick_time, s)
        copies = 2 if (f.duplicate and rng.random() < f.duplicate) else 1
        st["duplicated"] += copies - 1
        delay = 0.0
        if f.delay_ms and rng.random() < f.delay_fraction:
            delay = f.delay_ms * 1e-3
            st["delayed"] += 1
        if f.reorder and rng.random() < f.reorder and self._held is None:
            st["reordered"] += 1
            # sent after the next reply, or two periods later if none comes
            self._held = (item, addr, copies, time.perf_counter() + delay + 2.0 / self.rate)
            return
        self._schedule(item, addr, delay, copies)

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
        seq, y, k, tick, s = item
        now = time.perf_counter()
        counters = (s.accepted, s.rejected, self.stats["refused"] - s.refused_before)
        self._sendto(pk.encode(pk.OUTPUT, seq, [*y, *counters], index=k, stamp=tick,
                               age=now - tick, session=s.token, nonce=s.nonce, key=self.key),
                     addr)
        self.stats["replies"] += 1

    def _sendto(self, data, addr):
        try:
            self.sock.sendto(data, addr)
        except (BlockingIOError, ConnectionRefusedError, OSError):
            pass
