"""The plant server's session, sequence window and key, packet by packet.

Each datagram is handed to the server's handler directly, with the address of a real
socket of this process (replies arrive there): no clock, no scheduling, every verdict
exact. The same attacks from another process against a running loop are in
tests/test_realtime_processes.py.
"""

import socket

import numpy as np
import pytest

from umodel.config import parse_config
from umodel.realtime import Faults, HardwareSpec, PlantServer, UDPHardware
from umodel.realtime import packet as pk
from umodel.realtime.server import SEQ_WINDOW

KEY = b"0123456789abcdef0123456789abcdef"
TWO_BY_TWO = {
    "steps": 100, "seed": 1,
    "plant": {"type": "hammerstein", "poly": [[0.0, 1.0], [0.0, 1.0]],
              "a": [[[0.5, 0.0], [0.0, 0.5]]],
              "b": [[[0.0, 0.0], [0.0, 0.0]], [[0.5, 0.0], [0.0, 0.5]]],
              "u_min": [-1.0, -1.0], "u_max": [1.0, 1.0]},
    "reference": {"type": "steps", "levels": [[0.2, 0.1]], "hold": 50},
}


class Peer:
    """A UDP socket of this process talking to ``server`` through its handler."""

    def __init__(self, server, key=None):
        self.server, self.key = server, key
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.settimeout(0.0)
        self.addr = self.sock.getsockname()
        self.session = self.nonce = 0
        self.seq = self.useq = 0

    def send(self, data):
        self.server._handle(data, self.addr)

    def replies(self):
        """Every datagram that arrived (the server sent them before handle returned)."""
        out = []
        while True:
            try:
                out.append(pk.decode(self.sock.recv(4096), self.key))
            except (BlockingIOError, socket.timeout):
                return out

    def hello(self, nonce=1234):
        self.nonce = nonce
        self.seq += 1
        self.send(pk.encode(pk.HELLO, self.seq, nonce=nonce, key=self.key))
        (r,) = self.replies()
        if r.kind == pk.INFO:
            self.session = r.session
        return r

    def packet(self, kind, seq, values=(), **kw):
        kw = {"session": self.session, "nonce": self.nonce, "key": self.key, **kw}
        return pk.encode(kind, seq, values, **kw)

    def input(self, u, seq=None, **kw):
        if seq is None:
            self.useq += 1
            seq = self.useq
        self.send(self.packet(pk.INPUT, seq, u, **kw))

    def read(self):
        self.seq += 1
        self.send(self.packet(pk.READ, self.seq))
        (r,) = self.replies()
        return r

    def close(self):
        self.sock.close()


@pytest.fixture
def server():
    cfg = parse_config(TWO_BY_TWO)
    made = []

    def make(key=None, **kw):
        s = PlantServer(cfg.plant, "127.0.0.1", 0, 100.0, Faults(), np.random.default_rng(0),
                        key=key, log=lambda msg: None, **kw)
        s.start()
        made.append(s)
        return s
    yield make
    for s in made:
        s.close()


@pytest.fixture
def peers():
    made = []

    def make(server, key=None):
        p = Peer(server, key)
        made.append(p)
        return p
    yield make
    for p in made:
        p.close()


def test_hello_opens_a_session_bound_to_the_nonce(server, peers):
    srv = server()
    loop = peers(srv)
    info = loop.hello(nonce=2 ** 64 - 3)
    assert info.kind == pk.INFO and info.nonce == 2 ** 64 - 3 and info.session != 0
    assert info.values[:3] == (2, 2, 100.0)
    again = loop.hello(nonce=2 ** 64 - 3)   # a repeated HELLO: the same session
    assert again.session == info.session and srv.stats["sessions"] == 1


def test_a_forged_input_with_seq_2_31_minus_1_does_not_lock_out_the_loop(server, peers):
    # the attack that took the actuators: one INPUT with seq 2^31-1 and u = [1, 1]
    srv = server()
    loop, attacker = peers(srv), peers(srv)
    loop.hello()
    loop.input([0.25, -0.25])
    attacker.input([1.0, 1.0], seq=2 ** 31 - 1)                         # no session
    attacker.input([1.0, 1.0], seq=2 ** 31 - 1, session=loop.session,
                   nonce=loop.nonce)            # even with the session's numbers
    np.testing.assert_array_equal(srv._u, [0.25, -0.25])
    assert srv.stats["foreign"] == 2 and srv.stats["refused"] == 2
    for k in range(2, 50):                      # every later input of the loop applies
        loop.input([0.01 * k, 0.0])
        np.testing.assert_array_equal(srv._u, [0.01 * k, 0.0])
    assert srv.stats["inputs"] == 49 and srv.stats["rejected_inputs"] == 0


def test_within_the_session_only_a_bounded_window_ahead_is_accepted(server, peers):
    srv = server()
    loop = peers(srv)
    loop.hello()
    loop.input([0.1, 0.1])                                    # seq 1
    for seq in (2 ** 31 - 1, 1 + SEQ_WINDOW + 1, 1, 0, 2 ** 32 - 1):
        loop.input([1.0, 1.0], seq=seq)                       # far ahead, replayed, behind
    np.testing.assert_array_equal(srv._u, [0.1, 0.1])
    loop.input([0.2, 0.2], seq=1 + SEQ_WINDOW)                # the window's edge: applied
    np.testing.assert_array_equal(srv._u, [0.2, 0.2])
    out = loop.read()
    # OUTPUT = [y1, y2, accepted, rejected, refused]: the loop learns of the rejections
    assert out.kind == pk.OUTPUT and out.values[2:] == (2.0, 5.0, 0.0)


def test_a_replayed_packet_from_another_port_is_refused(server, peers):
    srv = server()
    loop, attacker = peers(srv), peers(srv)
    loop.hello()
    captured = loop.packet(pk.INPUT, 1, [0.5, 0.5])
    loop.send(captured)
    loop.useq = 1
    loop.input([0.1, 0.0])                     # seq 2
    attacker.send(captured)                    # the same bytes from another port
    loop.send(captured)                        # and from the loop's own address: behind
    np.testing.assert_array_equal(srv._u, [0.1, 0.0])
    assert srv.stats["foreign"] == 1 and srv.stats["rejected_inputs"] == 1
    read = attacker.packet(pk.READ, 9)         # the attacker cannot read the plant either
    attacker.send(read)
    (r,) = attacker.replies()
    assert r.kind == pk.REFUSE and r.values == (pk.NO_SESSION,)


def test_random_garbage_is_refused_and_changes_nothing(server, peers):
    srv = server()
    loop, attacker = peers(srv), peers(srv)
    loop.hello()
    loop.input([0.3, 0.3])
    rng = np.random.default_rng(12)
    n = 0
    for size in rng.integers(0, 200, 300):
        attacker.send(rng.bytes(int(size)))
        n += 1
    for _ in range(300):                       # well-formed, random fields
        kind = int(rng.choice([pk.READ, pk.INPUT, pk.BYE, pk.OUTPUT, pk.INFO]))
        vals = rng.normal(size=int(rng.integers(0, 5)))
        attacker.send(pk.encode(kind, int(rng.integers(0, 2 ** 32)), vals,
                                session=int(rng.integers(0, 2 ** 63)),
                                nonce=int(rng.integers(0, 2 ** 63))))
        n += 1
    np.testing.assert_array_equal(srv._u, [0.3, 0.3])
    assert srv.stats["refused"] == n and srv.stats["inputs"] == 1
    assert srv.session is not None and srv.session.addr == loop.addr
    loop.input([0.4, 0.4])
    np.testing.assert_array_equal(srv._u, [0.4, 0.4])
    out = loop.read()
    assert out.values[2:] == (2.0, 0.0, float(n))   # the loop is told of the forgeries


def test_a_second_hello_is_refused_while_the_session_lives(server, peers):
    srv = server(session_timeout=5.0)
    loop, other = peers(srv), peers(srv)
    loop.hello()
    r = other.hello(nonce=99)
    assert r.kind == pk.REFUSE and r.values == (pk.BUSY,)
    srv.session.last_seen -= 10.0               # the loop went silent for 10 s
    r = other.hello(nonce=99)
    assert r.kind == pk.INFO                    # now the other one may take over
    r = loop.read()                             # and the old loop is told so
    assert r.kind == pk.REFUSE and r.values == (pk.NO_SESSION,)


def test_bye_ends_the_session(server, peers):
    srv = server()
    loop, other = peers(srv), peers(srv)
    loop.hello()
    other.send(other.packet(pk.BYE, 5, session=loop.session, nonce=loop.nonce))
    assert srv.session is not None                # a BYE from elsewhere is refused
    loop.send(loop.packet(pk.BYE, 5))
    assert srv.session is None and other.hello(nonce=7).kind == pk.INFO


def test_with_a_key_only_packets_with_the_right_mac_count(server, peers):
    srv = server(key=KEY)
    loop = peers(srv, KEY)
    plain, wrong = peers(srv), peers(srv, b"another key of 32 bytes.........")
    r = plain.hello()
    assert r.kind == pk.REFUSE and r.values == (pk.KEY_REQUIRED,)
    r = wrong.hello()
    assert r.kind == pk.REFUSE and r.values == (pk.BAD_MAC,) and not r.authentic
    info = loop.hello()
    assert info.kind == pk.INFO and info.authentic
    loop.input([0.5, 0.5])
    # a wrong MAC on a packet of the session, from the session's own address
    forged = pk.encode(pk.INPUT, 2, [1.0, 1.0], session=loop.session, nonce=loop.nonce,
                       key=b"another key of 32 bytes.........")
    loop.send(forged)
    tampered = bytearray(loop.packet(pk.INPUT, 3, [0.5, 0.5]))
    tampered[pk.HEADER.size] ^= 0x40             # a bit of u_1 changed in flight
    loop.send(bytes(tampered))
    no_mac = pk.encode(pk.INPUT, 4, [1.0, 1.0], session=loop.session, nonce=loop.nonce)
    loop.send(no_mac)
    np.testing.assert_array_equal(srv._u, [0.5, 0.5])
    assert srv.stats["unauthenticated"] == 5 and srv.stats["inputs"] == 1
    loop.input([0.25, 0.25], seq=5)
    np.testing.assert_array_equal(srv._u, [0.25, 0.25])
    out = loop.read()
    assert out.authentic and out.values[2:] == (2.0, 0.0, 3.0)


def test_a_server_without_a_key_refuses_a_client_with_one(server, peers):
    srv = server()
    r = peers(srv, KEY).hello()
    assert r.kind == pk.REFUSE and r.values == (pk.NO_KEY,)
    assert srv.session is None


def test_the_client_reports_a_lost_session_and_rejected_inputs():
    # the adapter against a server run in a thread; waits are bounded by generous timeouts
    import threading
    cfg = parse_config(TWO_BY_TWO)
    srv = PlantServer(cfg.plant, "127.0.0.1", 0, 50.0, Faults(), np.random.default_rng(0),
                      log=lambda msg: None)
    stop = threading.Event()
    t = threading.Thread(target=srv.serve, kwargs={"should_stop": stop.is_set}, daemon=True)
    t.start()
    spec = HardwareSpec(2, 2, [-1.0, -1.0], [1.0, 1.0], [0.0, 0.0])
    hw = UDPHardware(srv.address, spec, open_timeout=30.0)
    try:
        hw.open()
        hw.write([0.1, 0.1])
        hw._useq += 2 * SEQ_WINDOW            # as if someone had pushed the seq ahead
        hw.write([0.2, 0.2])
        r = _read_until(hw, lambda: hw.rejected_inputs >= 1)
        assert r is not None and hw.link_stats() == {
            "inputs_sent": 2, "inputs_accepted": 1, "inputs_rejected": 1,
            "server_refused_packets": 0}
        assert hw.link_error is None
        hw2 = UDPHardware(srv.address, spec, open_timeout=30.0)
        with pytest.raises(Exception, match="serving another session"):
            hw2.open()
        srv.session.last_seen -= 100.0        # silent for 100 s: hw2 may take over
        hw2.open()
        assert _read_until(hw, lambda: hw.link_error is not None) is None
        assert "refused this loop's session" in hw.link_error
        hw2.close()
    finally:
        hw.is_open = False
        hw.sock.close()
        stop.set()
        t.join(30)
        srv.close()


def _read_until(hw, done, tries=200):
    r = None
    for _ in range(tries):
        r = hw.read(1.0)
        if done():
            return r
    raise AssertionError("the condition never held")


TWO_BY_TWO_TOML = """
steps = 100
seed = 1
[plant]
type = "hammerstein"
poly = [[0.0, 1.0], [0.0, 1.0]]
a = [[[0.5, 0.0], [0.0, 0.5]]]
b = [[[0.0, 0.0], [0.0, 0.0]], [[0.5, 0.0], [0.0, 0.5]]]
u_min = [-1.0, -1.0]
u_max = [1.0, 1.0]
[reference]
type = "steps"
levels = [[0.2, 0.1]]
hold = 50
[controller]
type = "pid"
kp = 0.3
ki = 0.1
kd = 0.0
"""


def test_the_command_stops_with_status_1_when_its_inputs_are_rejected(tmp_path, monkeypatch,
                                                                     capsys):
    # every input of this loop jumps the sequence past the server's window, as inputs do
    # when something else drives the session: the server rejects them, says so in its
    # replies, and the loop stops past --max-rejected-inputs
    import json
    import threading

    from umodel.cli.main import main
    cfg_path = tmp_path / "c.toml"
    cfg_path.write_text(TWO_BY_TWO_TOML)
    srv = PlantServer(parse_config(TWO_BY_TWO).plant, "127.0.0.1", 0, 50.0, Faults(),
                      np.random.default_rng(0), log=lambda msg: None)
    stop = threading.Event()
    t = threading.Thread(target=srv.serve, kwargs={"should_stop": stop.is_set}, daemon=True)
    t.start()
    orig = UDPHardware._write

    def jumping(self, u):
        self._useq += 2 * SEQ_WINDOW
        orig(self, u)
    monkeypatch.setattr(UDPHardware, "_write", jumping)
    try:
        rc = main(["realtime", str(cfg_path), "--rate", "50", "--duration", "60",
                   "--plant-address", srv.address, "--json", "--max-rejected-inputs", "5",
                   "--watchdog-s", "30", "--max-miss-fraction", "1"])
    finally:
        stop.set()
        t.join(30)
        srv.close()
    out, err = capsys.readouterr()
    assert rc == 1, err
    s = json.loads(out.strip().splitlines()[-1])
    assert s["inputs_rejected"] > 5 and s["inputs_accepted"] == 0
    assert "rejected" in s["stop_reason"] and "more than 5" in s["stop_reason"]
    assert s["samples"] < 60 * 50
    (line,) = [x for x in err.splitlines() if x.startswith("umodel realtime: stopped:")]
    assert "of this loop's inputs (more than 5)" in line
    assert srv.stats["rejected_inputs"] >= s["inputs_rejected"]
    assert srv.stats["inputs"] == 0          # not one of them drove the plant
