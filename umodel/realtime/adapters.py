"""Adapters that ship: a simulated plant in-process, the UDP client, a serial line.

* :class:`SimulatedHardware` runs a configured plant in the same process on the loop's
  clock; on a :class:`~umodel.realtime.hardware.VirtualClock` the run is deterministic and
  sample for sample the same as :func:`umodel.simulation.simulate` (up to a divergence:
  the loop stops there with the safe input, ``simulate`` holds the input to the end).
* :class:`UDPHardware` talks to ``umodel plant-server`` (or any rig that speaks
  :mod:`umodel.realtime.packet`).
* :class:`SerialHardware` talks to a microcontroller board over a serial line (pyserial)
  with the ASCII line protocol below, easy to write in firmware::

      host -> board   "R <seq>\\n"                     read request
      board -> host   "Y <seq> <index> <y1> ... <yp>\\n"  the latest sample
      host -> board   "U <seq> <u1> ... <um>\\n"        inputs (no reply)

  Numbers are decimal (``%.17g``; ``nan`` allowed for a failed sensor). A line that does
  not parse is counted and skipped.
"""

from __future__ import annotations

import math
import secrets
import select
import socket
import threading
import time
from urllib.parse import urlparse

import numpy as np

from ..errors import ConfigError
from . import packet as pk
from .hardware import Clock, HardwareError, HardwareInterface, HardwareSpec, Reading

__all__ = ["SimulatedHardware", "UDPHardware", "SerialHardware", "parse_udp_address"]


# ------------------------------------------------------------------ simulated
class SimulatedHardware(HardwareInterface):
    """A plant advanced on ``clock`` at ``rate`` samples per second.

    Parameters
    ----------
    plant : Plant
    clock : Clock
        The loop's clock; the plant advances one sample per ``1/rate`` of its time.
    rate : float
        Plant samples per second.
    noise : (n, p) array, optional
        ``v(k)`` added to the output of sample ``k`` (cycled if the run is longer).
    drop, nan : float
        Share of reads that return nothing / return NaN (fault tests).
    rng : numpy.random.Generator, optional
        Randomness of the faults.

    On a real clock the plant catches up at most :attr:`MAX_CATCH_UP_S` of its time per
    read or write: a machine too slow (or too busy) to simulate the plant at ``rate``
    stretches the plant's time instead of spending ever longer catching up (the samples
    it did not simulate are counted in ``lag_samples``). On a virtual clock nothing is
    left out. Reads and writes take a lock: the loop's watchdog thread may write.
    """

    #: the most plant time simulated in one read or write on a real clock, seconds
    MAX_CATCH_UP_S = 0.1

    def __init__(self, plant, clock: Clock, rate: float, noise=None, drop: float = 0.0,
                 nan: float = 0.0, rng: np.random.Generator | None = None, spec=None):
        from .hardware import spec_of_plant
        super().__init__(spec or spec_of_plant(plant))
        self.plant, self.clock, self.rate = plant, clock, float(rate)
        self.noise = None if noise is None else np.asarray(noise, float)
        self.drop, self.nan = float(drop), float(nan)
        self.rng = rng if rng is not None else np.random.default_rng(0)
        self.u_applied = []
        self.lag_samples = 0
        self._lock = threading.Lock()

    def _open(self):
        self.state = self.plant.initial_state()
        self.k = 0
        self.t_start = self.clock.now()
        self.u = self.spec.safe_input.copy()

    def _close(self):
        state, self.state = getattr(self, "state", None), None
        if state is not None:
            self.plant.release(state)        # an FMU's instance is freed with the link

    def _advance(self):
        target = math.floor((self.clock.now() - self.t_start) * self.rate + 1e-6)
        cap = max(1, math.ceil(self.MAX_CATCH_UP_S * self.rate))
        if not self.clock.virtual and target - self.k > cap:
            skip = target - self.k - cap     # the plant's time stretches by these samples
            self.t_start += skip / self.rate
            self.lag_samples += skip
            target -= skip
        while self.k < target:
            self.state = self.plant.step(self.state, self.u)
            self.u_applied.append(self.u.copy())
            self.k += 1

    def _read(self, timeout):
        with self._lock:
            return self._read_locked()

    def _read_locked(self):
        self._advance()
        if self.drop and self.rng.random() < self.drop:
            return None
        y = self.plant.output(self.state)
        if self.noise is not None and len(self.noise):
            y = y + self.noise[self.k % len(self.noise)]
        if self.nan and self.rng.random() < self.nan:
            y = np.full_like(y, np.nan)
        return Reading(y, self.t_start + self.k / self.rate, self.k, None)

    def _write(self, u):
        with self._lock:
            self._advance()
            self.u = u.copy()

    def link_stats(self) -> dict:
        return {"inputs_rejected": self.rejected_inputs,
                "simulated_plant_lag_samples": self.lag_samples}


# ------------------------------------------------------------------------ UDP
def parse_udp_address(text: str, option: str = "--plant-address") -> tuple[str, int]:
    """``udp://HOST:PORT`` -> ``(host, port)``; ConfigError naming ``option`` otherwise."""
    u = urlparse(text)
    if u.scheme != "udp" or not u.hostname:
        raise ConfigError(option, f"expected udp://HOST:PORT, got {text!r}")
    try:
        port = u.port
    except ValueError:
        port = None
    if port is None or u.path not in ("", "/"):
        raise ConfigError(option, f"expected udp://HOST:PORT with a port 0-65535, got "
                                  f"{text!r}")
    return u.hostname, port


class UDPHardware(HardwareInterface):
    """Client of ``umodel plant-server``: one READ/OUTPUT round trip and one INPUT per sample.

    ``open`` opens a session (HELLO with a fresh random nonce, INFO with the server's
    session number); every later packet carries both, and with a ``key`` a MAC. A reply
    is matched to its request by sequence number, session and nonce: replies to older
    requests (delayed, duplicated, reordered) are counted in ``late`` and ignored,
    malformed or unauthenticated datagrams in ``malformed``; a request without a matching
    reply before the timeout is counted in ``lost`` and the read returns None.

    Every ``OUTPUT`` carries the server's counters of the session: ``inputs_accepted``,
    ``rejected_inputs`` (inputs of this client the server rejected) and
    ``server_refused`` (packets not of the live session the server refused). A ``REFUSE``
    of this client's session sets ``link_error``.
    """

    def __init__(self, address: str, spec: HardwareSpec, open_timeout: float = 5.0,
                 key: bytes | None = None):
        super().__init__(spec)
        self.address = address
        self.host, self.port = parse_udp_address(address)
        self.open_timeout = open_timeout
        self.key = key or None
        self.lost = self.late = self.malformed = 0
        self.inputs_sent = self.inputs_accepted = self.server_refused = 0
        self._seq = 0
        self._useq = 0
        self.nonce = secrets.randbits(64)
        self.session = 0
        self.server_rate = None

    def _open(self):
        try:
            infos = socket.getaddrinfo(self.host, self.port, socket.AF_INET, socket.SOCK_DGRAM)
        except OSError as exc:
            raise ConfigError("--plant-address", f"cannot resolve {self.host!r}: {exc}")
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.setblocking(False)
        # a connected socket: the kernel drops datagrams from any other address
        self.sock.connect(infos[0][4])
        deadline = time.monotonic() + self.open_timeout
        info = None
        while info is None and time.monotonic() < deadline:
            self._seq += 1
            self._send(pk.encode(pk.HELLO, self._seq, nonce=self.nonce, key=self.key))
            info = self._wait((pk.INFO, pk.REFUSE), self._seq,
                              min(0.1, deadline - time.monotonic()))
        if info is None:
            self.sock.close()
            raise HardwareError(f"no plant server answers at {self.address} "
                                f"(waited {self.open_timeout:g} s)")
        if info.kind == pk.REFUSE:
            self.sock.close()
            raise HardwareError(f"the plant server at {self.address} refused the session: "
                                f"{_refuse_reason(info)}")
        self.session = info.session
        v = info.values
        p, m = (int(v[0]), int(v[1])) if len(v) >= 2 else (-1, -1)
        if (p, m) != (self.spec.n_outputs, self.spec.n_inputs):
            self._close()
            raise HardwareError(f"the server at {self.address} serves a plant with {p} "
                                f"outputs and {m} inputs; the configuration has "
                                f"{self.spec.n_outputs} and {self.spec.n_inputs}")
        self.server_rate = float(v[2]) if len(v) > 2 else None

    def _close(self):
        self._send(pk.encode(pk.BYE, self._seq + 1, session=self.session, nonce=self.nonce,
                             key=self.key))
        self.sock.close()

    def _send(self, data: bytes):
        try:
            self.sock.send(data)
        except (ConnectionRefusedError, BlockingIOError):
            pass  # nobody listening (yet), or the buffer is full: same as a lost packet

    def _trusted(self, pkt) -> bool:
        """Whether a decoded reply may be believed (its MAC, its session, its nonce)."""
        if pkt.nonce != self.nonce or (self.session and pkt.session != self.session):
            return False
        if pkt.kind == pk.REFUSE and not self.session and len(pkt.values) == 1 \
                and pkt.values[0] in (pk.NO_KEY, pk.BAD_MAC, pk.KEY_REQUIRED):
            return True  # during the handshake: the two sides' keys differ, no MAC holds
        return pkt.authentic if self.key else not pkt.signed

    def _wait(self, kinds, seq: int, timeout: float, n_values: int | None = None):
        deadline = time.perf_counter() + timeout
        while True:
            try:
                data = self.sock.recv(2048)
            except BlockingIOError:
                rest = deadline - time.perf_counter()
                if rest <= 0:
                    return None
                select.select([self.sock], [], [], rest)
                continue
            except ConnectionRefusedError:
                data = None
            if data is None:
                if time.perf_counter() >= deadline:
                    return None
                continue
            try:
                pkt = pk.decode(data, self.key)
            except pk.PacketError:
                self.malformed += 1
                continue
            if not self._trusted(pkt):
                self.malformed += 1
                continue
            if pkt.kind in kinds and pkt.seq == seq:
                if pkt.kind == pk.REFUSE:
                    return pkt
                if n_values is not None and len(pkt.values) != n_values:
                    self.malformed += 1  # right header, wrong size: not this plant's sample
                    continue
                return pkt
            self.late += 1

    def _read(self, timeout):
        self._seq += 1
        self._send(pk.encode(pk.READ, self._seq, stamp=time.perf_counter(),
                             session=self.session, nonce=self.nonce, key=self.key))
        p = self.spec.n_outputs
        pkt = self._wait((pk.OUTPUT, pk.REFUSE), self._seq, timeout, p + 3)
        if pkt is None:
            self.lost += 1
            return None
        if pkt.kind == pk.REFUSE:
            self.lost += 1
            self.link_error = f"the plant server refused this loop's session: " \
                              f"{_refuse_reason(pkt)}"
            return None
        accepted, rejected, refused = (int(v) for v in pkt.values[p:])
        self.inputs_accepted = max(self.inputs_accepted, accepted)
        self.rejected_inputs = max(self.rejected_inputs, rejected)
        self.server_refused = max(self.server_refused, refused)
        return Reading(np.array(pkt.values[:p]), pkt.stamp, pkt.index, pkt.age)

    def _write(self, u):
        self._useq += 1
        self.inputs_sent += 1
        self._send(pk.encode(pk.INPUT, self._useq, u, stamp=time.perf_counter(),
                             session=self.session, nonce=self.nonce, key=self.key))

    def link_stats(self) -> dict:
        return {"inputs_sent": self.inputs_sent, "inputs_accepted": self.inputs_accepted,
                "inputs_rejected": self.rejected_inputs,
                "server_refused_packets": self.server_refused}


def _refuse_reason(pkt) -> str:
    code = int(pkt.values[0]) if len(pkt.values) == 1 and math.isfinite(pkt.values[0]) else 0
    return pk.REFUSE_REASONS.get(code, f"reason code {code}")


# --------------------------------------------------------------------- serial
class SerialHardware(HardwareInterface):
    """A board on a serial line (pyserial URL or device path), ASCII line protocol."""

    def __init__(self, port: str, spec: HardwareSpec, baudrate: int = 115200):
        super().__init__(spec)
        self.port, self.baudrate = port, baudrate
        self.lost = self.late = self.malformed = 0
        self._seq = 0

    def _open(self):
        try:
            import serial
        except ImportError as exc:  # pragma: no cover - pyserial is a dependency
            raise HardwareError("the serial adapter needs pyserial (pip install pyserial)") \
                from exc
        try:
            self.ser = serial.serial_for_url(self.port, baudrate=self.baudrate, timeout=0.1,
                                             write_timeout=0.1)
        except (serial.SerialException, ValueError) as exc:
            raise HardwareError(f"cannot open serial port {self.port!r}: {exc}")
        self.ser.reset_input_buffer()

    def _close(self):
        self.ser.close()

    def _read(self, timeout):
        self._seq += 1
        self.ser.write(f"R {self._seq}\n".encode())
        deadline = time.perf_counter() + timeout
        while True:
            rest = deadline - time.perf_counter()
            if rest <= 0:
                self.lost += 1
                return None
            self.ser.timeout = rest
            line = self.ser.readline()
            if not line.endswith(b"\n"):
                continue  # timed out mid-line: try again until the deadline
            parts = line.split()
            try:
                if parts[0] != b"Y" or len(parts) != 3 + self.spec.n_outputs:
                    raise ValueError(line)
                seq, index = int(parts[1]), int(parts[2])
                y = np.array([float(v) for v in parts[3:]])
            except (ValueError, IndexError):
                self.malformed += 1
                continue
            if seq != self._seq:
                self.late += 1
                continue
            return Reading(y, time.perf_counter(), index, None)

    def _write(self, u):
        self._seq += 1
        self.ser.write(("U %d %s\n" % (self._seq, " ".join("%.17g" % v for v in u))).encode())
