"""The plant server and the real-time loop as separate processes on 127.0.0.1.

Every process is bounded (``--duration`` and a ``timeout``) and killed in a finally.
The machine may be busy: assertions are about behaviour (counts, exit codes, logs), not
about timing figures (those are in benchmarks/realtime_bench.py). Events are awaited
(a line on stderr, rows in a log), never slept for, and a loop whose watchdog is not the
point runs with ``--watchdog-s 30``, so that a neighbour stealing the CPU for a while
cannot end it.
"""

import json
import os
import signal
import socket
import queue
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest

from umodel.realtime import packet as pk

ROOT = Path(__file__).resolve().parents[1]
HX = str(ROOT / "examples" / "heat_exchanger.toml")
ARM = str(ROOT / "examples" / "robot_arm.toml")
ENV = {**os.environ, "PYTHONPATH": str(ROOT)}
CALM = ("--watchdog-s", 30)       # the loop's watchdog, where it is not the point

SISO_TOML = """
steps = 400
seed = 1
[plant]
type = "hammerstein"
poly = [[0.0, 1.0, 0.5]]
a = [[[0.6]]]
b = [[[0.0]], [[0.4]]]
u_min = [-1.0]
u_max = [1.0]
[reference]
type = "steps"
levels = [[0.3], [0.8], [0.1]]
hold = 100
[controller]
type = "pid"
kp = 0.5
ki = 0.2
kd = 0.0
"""


@pytest.fixture
def siso(tmp_path):
    p = tmp_path / "siso.toml"
    p.write_text(SISO_TOML)
    return str(p)


def _default_sigint():
    # a shell without job control starts background jobs with SIGINT ignored, and Python
    # then installs no KeyboardInterrupt handler: the Ctrl-C tests need the default
    signal.signal(signal.SIGINT, signal.SIG_DFL)


def _umodel(*args, **kw):
    return subprocess.Popen([sys.executable, "-m", "umodel", *map(str, args)], env=ENV,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            preexec_fn=_default_sigint, **kw)


class Server:
    """``umodel plant-server`` on a free port; ``address`` once it listens.

    A thread reads the server's stderr line by line into a queue (a select() on a
    buffered pipe can miss lines already read ahead), so :meth:`wait_for` sees each line.
    """

    def __init__(self, config, rate, duration, *extra):
        self.proc = _umodel("plant-server", config, "--address", "udp://127.0.0.1:0",
                            "--rate", rate, "--duration", duration, "--json", *extra)
        self.lines = queue.Queue()
        self.seen = []
        threading.Thread(target=self._pump, daemon=True).start()
        # with --json the "listening" line is on stderr (stdout: one JSON object), after
        # a warning if real-time priority was refused
        line = self._next_starting("listening on ", 120)
        if not line.startswith("listening on "):
            self.stop()
            raise RuntimeError(f"server did not start: {self.seen!r}")
        self.address = line.split()[2]
        self.port = int(self.address.rsplit(":", 1)[1])

    def _pump(self):
        for line in self.proc.stderr:
            self.lines.put(line)
        self.lines.put("")                                   # end of the stream

    def _next_starting(self, prefix, timeout):
        deadline = time.monotonic() + timeout
        while True:
            try:
                line = self.lines.get(timeout=max(0.0, deadline - time.monotonic()))
            except queue.Empty:
                return ""
            self.seen.append(line)
            if not line or line.startswith(prefix):
                return line

    def wait_for(self, text, timeout=120):
        """The server's next stderr line that starts with ``umodel plant-server: text``."""
        line = self._next_starting(f"umodel plant-server: {text}", timeout)
        assert line, f"the server never said {text!r} (it said {self.seen!r})"
        return line

    def stats(self, timeout=120):
        # --json: stdout is exactly one small object, written at the end (no pipe fills)
        self.proc.wait(timeout=timeout)
        return json.loads(self.proc.stdout.read())

    def stop(self):
        if self.proc.poll() is None:
            self.proc.kill()
        self.proc.wait(timeout=10)


def _run(*args, timeout=180):
    p = subprocess.run([sys.executable, "-m", "umodel", *map(str, args)], env=ENV,
                       capture_output=True, text=True, timeout=timeout)
    return p


def _summary(p):
    return json.loads(p.stdout.strip().splitlines()[-1])


KEYS = {"samples", "deadline_misses", "period_jitter_us_p50", "period_jitter_us_p99",
        "compute_us_p99", "packets_lost", "stale_samples", "rmse", "diverged"}


def test_loop_against_server_reports_the_contract_keys(tmp_path):
    srv = Server(HX, 200, 300)
    try:
        log = tmp_path / "run.csv"
        p = _run("realtime", HX, "--rate", 200, "--duration", 1.5, "--plant-address",
                 srv.address, "--json", "--log", log, "--max-miss-fraction", 1, *CALM)
        assert p.returncode == 0, p.stderr
        s = _summary(p)
        assert KEYS <= set(s)
        assert s["samples"] > 0 and s["releases"] == 300 and not s["diverged"]
        assert s["samples"] + s["skipped_releases"] == 300
        rows = np.genfromtxt(log, delimiter=",", names=True)
        assert len(rows) == s["samples"]
        assert np.sum(rows["fresh"]) > 0.1 * s["samples"]  # the plant really answered
        assert s["inputs_rejected"] == 0 and s["server_refused_packets"] == 0
        assert 0 < s["inputs_accepted"] <= s["inputs_sent"]
    finally:
        srv.stop()


def test_faults_drop_duplicate_reorder_nan_are_survived_and_counted(siso):
    srv = Server(siso, 100, 300, "--drop", 0.1, "--duplicate", 0.2, "--reorder", 0.1,
                 "--nan", 0.1, "--seed", 4)
    try:
        p = _run("realtime", siso, "--rate", 100, "--duration", 2, "--plant-address",
                 srv.address, "--json", "--max-miss-fraction", 1, *CALM)
        assert p.returncode == 0, p.stderr
        s = _summary(p)
        assert s["samples"] > 50 and not s["diverged"] and s["stop_reason"] is None
        assert s["packets_lost"] > 0          # dropped (and reordered past the window)
        assert s["rejected_readings"] > 0     # NaN readings never reach the controller
        assert s["late_replies"] > 0          # duplicates and reordered replies ignored
        assert all(np.isfinite(v) for v in s["rmse"])
    finally:
        srv.stop()


def test_delayed_replies_are_late_and_the_input_is_held(siso):
    srv = Server(siso, 100, 300, "--delay-ms", 30, "--delay-fraction", 0.2, "--seed", 2)
    try:
        p = _run("realtime", siso, "--rate", 100, "--duration", 1.5, "--plant-address",
                 srv.address, "--json", "--max-miss-fraction", 1, *CALM)
        assert p.returncode == 0, p.stderr
        s = _summary(p)
        assert s["packets_lost"] > 5 and s["stale_samples"] >= s["packets_lost"]
        assert not s["diverged"]
    finally:
        srv.stop()


def test_a_plant_that_stops_answering_stops_the_loop_with_status_1(siso, tmp_path):
    srv = Server(siso, 100, 300)
    log = tmp_path / "l.csv"
    loop = _umodel("realtime", siso, "--rate", 100, "--duration", 60, "--plant-address",
                   srv.address, "--json", "--watchdog-s", 3, "--log", log,
                   "--max-miss-fraction", 1)
    try:
        _wait_for_rows(log, 5)
        srv.proc.kill()                       # the plant is gone mid-run
        out, err = loop.communicate(timeout=120)
        assert loop.returncode == 1, err
        assert "plant stopped answering" in err and "Traceback" not in err
        s = json.loads(out.strip().splitlines()[-1])
        assert "stopped answering" in s["stop_reason"] and 0 < s["samples"] < 6000
        rows = np.genfromtxt(log, delimiter=",", names=True)
        assert len(rows) == s["samples"]
    finally:
        for p in (loop, srv.proc):
            if p.poll() is None:
                p.kill()
            p.wait(timeout=10)


def test_ctrl_c_applies_safe_state_closes_the_log_and_prints_the_summary(siso, tmp_path):
    srv = Server(siso, 100, 300)
    log = tmp_path / "c.csv"
    loop = _umodel("realtime", siso, "--rate", 100, "--duration", 60, "--plant-address",
                   srv.address, "--json", "--log", log, "--max-miss-fraction", 1, *CALM)
    try:
        _wait_for_rows(log, 5)
        loop.send_signal(signal.SIGINT)
        out, err = loop.communicate(timeout=60)
        assert loop.returncode == 130, err
        s = json.loads(out.strip().splitlines()[-1])
        assert s["stop_reason"].startswith("interrupted") and s["samples"] > 0
        text = log.read_text()
        assert text.endswith("\n")
        assert len(text.splitlines()) == s["samples"] + 1
        srv.wait_for("session from")               # opened by the loop
        srv.wait_for("session from")               # ... and ended by its BYE
        srv.wait_for("no input for")               # then the server's own watchdog
        srv.proc.send_signal(signal.SIGINT)
        stats = srv.stats()
        assert stats["inputs"] >= s["samples"]  # every sample wrote, plus the safe state
        assert stats["watchdog_trips"] >= 1 and stats["byes"] == 1
    finally:
        for p in (loop, srv.proc):
            if p.poll() is None:
                p.kill()
            p.wait(timeout=10)


def _wait_for_rows(path, n, timeout=180):
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if path.exists() and path.read_text().count("\n") > n:
            return
        time.sleep(0.05)
    raise AssertionError(f"{path} never had {n} rows")


def test_log_survives_sigkill_up_to_its_last_complete_row(tmp_path):
    log = tmp_path / "k.csv"
    loop = _umodel("realtime", HX, "--rate", 200, "--duration", 60, "--log", log,
                   "--max-miss-fraction", 1, *CALM)
    try:
        _wait_for_rows(log, 2)
        time.sleep(1.0)
        loop.send_signal(signal.SIGKILL)
        loop.wait(timeout=10)
    finally:
        if loop.poll() is None:
            loop.kill()
        loop.wait(timeout=10)
    text = log.read_text()
    lines = text.split("\n")
    complete = lines[:-1]           # everything before the last newline
    header = complete[0].split(",")
    assert header[:3] == ["time", "deadline", "release"]
    rows = [np.array(line.split(","), float) for line in complete[1:]]
    assert len(rows) >= 10          # ~1 s at 200 Hz, flushed every 100 ms
    assert all(r.size == len(header) for r in rows)
    assert np.all(np.diff([r[2] for r in rows]) >= 1)  # releases increase


def test_server_ignores_malformed_packets_and_keeps_answering(siso):
    srv = Server(siso, 100, 300)
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        s.settimeout(60.0)
        to = ("127.0.0.1", srv.port)
        s.sendto(pk.encode(pk.HELLO, 1, nonce=42), to)
        info = pk.decode(s.recv(2048))
        assert info.kind == pk.INFO and info.nonce == 42
        ids = {"session": info.session, "nonce": 42}
        bad = [b"", b"garbage", pk.encode(pk.READ, 1, **ids)[:-1],
               pk.encode(pk.OUTPUT, 1, [1.0], **ids)[:-4],
               b"UMRT" + bytes([9]) + pk.encode(pk.READ, 1, **ids)[5:],
               pk.encode(pk.OUTPUT, 1, [1.0], **ids)]        # a kind clients do not send
        for b in bad:
            s.sendto(b, to)
        s.sendto(pk.encode(pk.INPUT, 5, [0.1, 0.2], **ids), to)  # wrong number of inputs
        s.sendto(pk.encode(pk.READ, 77, **ids), to)
        reply = pk.decode(s.recv(2048))
        assert reply.kind == pk.OUTPUT and reply.seq == 77 and len(reply.values) == 1 + 3
        # [y, inputs accepted, inputs rejected, packets refused]
        assert reply.values[1:] == (0.0, 1.0, float(len(bad)))
        srv.proc.send_signal(signal.SIGINT)
        stats = srv.stats()
        assert stats["malformed"] == len(bad) and stats["rejected_inputs"] == 1
    finally:
        s.close()
        srv.stop()


def test_wrong_plant_size_on_the_server_is_a_clear_error(siso):
    srv = Server(siso, 100, 300)
    try:
        p = _run("realtime", HX, "--rate", 100, "--duration", 1, "--plant-address",
                 srv.address)
        assert p.returncode == 1
        assert "1 outputs and 1 inputs" in p.stderr and "Traceback" not in p.stderr
    finally:
        srv.stop()


def test_an_address_that_cannot_be_bound_is_refused_cleanly(siso):
    hold = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    hold.bind(("127.0.0.1", 0))
    port = hold.getsockname()[1]
    try:
        p = _run("plant-server", siso, "--address", f"udp://127.0.0.1:{port}",
                 "--duration", 1, timeout=30)
        assert p.returncode == 2
        assert "--address: cannot bind" in p.stderr and "Traceback" not in p.stderr
    finally:
        hold.close()


@pytest.mark.parametrize("args, word", [
    (["plant-server", "{cfg}", "--address", "tcp://127.0.0.1:1"], "--address"),
    (["plant-server", "{cfg}", "--address", "udp://127.0.0.1:1", "--drop", "1.5"], "--drop"),
    (["realtime", "{cfg}", "--rate", "0", "--duration", "1"], "--rate"),
    (["realtime", "{cfg}", "--rate", "1e9", "--duration", "1"], "--rate"),
    (["realtime", "{cfg}", "--rate", "100", "--duration", "1", "--plant-address",
      "udp://nowhere"], "--plant-address"),
    (["realtime", "{cfg}", "--rate", "100", "--duration", "1", "--log", "/no/such/x.csv"],
     "--log"),
    # examples/robot_arm.toml has metrics.warmup = 80: 8 s at 10 Hz is 80 samples, and the
    # option that set the length is named, not the file's steps
    (["realtime", ARM, "--rate", "10", "--duration", "8", "--virtual-time"], "--duration"),
    # bounded: 1e12 s would be 1e14 samples (a hang, then memory): refused at once
    (["realtime", "{cfg}", "--rate", "100", "--duration", "1e12", "--virtual-time"],
     "--duration"),
    (["realtime", "{cfg}", "--rate", "100", "--duration", "1e308", "--virtual-time"],
     "--duration"),
    (["realtime", "{cfg}", "--rate", "100", "--duration", "1", "--log", ""], "--log"),
    (["realtime", "{cfg}", "--rate", "100", "--duration", "1", "--plant-address", ""],
     "--plant-address"),
    (["realtime", "{cfg}", "--rate", "100", "--duration", "1", "--serial", ""], "--serial"),
    (["realtime", "{cfg}", "--rate", "100", "--duration", "1", "--watchdog-s", "1e308"],
     "--watchdog-s"),
    (["realtime", "{cfg}", "--rate", "100", "--duration", "1", "--max-rejected-inputs",
      "-1"], "--max-rejected-inputs"),
    (["realtime", "{cfg}", "--rate", "100", "--duration", "1", "--rt-priority", "0"],
     "--rt-priority"),
    # off loopback, a key is required on both sides
    (["plant-server", "{cfg}", "--address", "udp://0.0.0.0:0"], "--key-file"),
    (["plant-server", "{cfg}", "--address", "udp://0.0.0.0:0"], "--address"),
    (["realtime", "{cfg}", "--rate", "100", "--duration", "1", "--plant-address",
      "udp://192.0.2.1:47000"], "--key-file"),
    (["realtime", "{cfg}", "--rate", "100", "--duration", "1", "--plant-address",
      "udp://0.0.0.0:47000"], "--plant-address"),
    (["realtime", "{cfg}", "--rate", "100", "--duration", "1", "--key-file", "{cfg}"],
     "--key-file"),                                  # a key without a plant server
    (["plant-server", "{cfg}", "--address", "udp://127.0.0.1:0", "--key-file",
      "/no/such/key"], "--key-file"),
    (["plant-server", "{cfg}", "--address", "udp://127.0.0.1:0", "--key-file", "/tmp"],
     "--key-file"),                                  # not a regular file
    (["plant-server", "{cfg}", "--address", "udp://127.0.0.1:0", "--key-file", "{short}"],
     "--key-file"),                                  # 15 bytes
    (["plant-server", "{cfg}", "--address", "udp://127.0.0.1:0", "--session-timeout-s",
      "inf"], "--session-timeout-s"),
])
def test_bad_options_exit_2_without_traceback(siso, tmp_path, args, word):
    short = tmp_path / "short.key"
    short.write_bytes(b"0123456789abcde\n")
    p = _run(*[a.format(cfg=siso, short=short) for a in args], timeout=120)
    assert p.returncode == 2, p.stderr
    assert word in p.stderr and "Traceback" not in p.stderr
    assert len(p.stderr.strip().splitlines()) == 1


def test_a_rate_the_loop_cannot_hold_leaves_no_log(tmp_path):
    log = tmp_path / "r.csv"
    # the readable reference step (hundreds of us) cannot hold 20 kHz on any machine; the
    # compiled one (tens of us) sometimes nearly can, so the test pins the engine. A busy
    # machine only misses more; the watchdog, which a stolen CPU could trip first, is set
    # far beyond the one second the rate check takes.
    p = _run("realtime", HX, "--rate", 20000, "--duration", 3, "--log", log,
             "--engine", "python", *CALM)
    assert p.returncode == 1, p.stderr
    assert "cannot hold 20000 Hz" in p.stderr and "Traceback" not in p.stderr
    assert not log.exists()
    assert list(tmp_path.iterdir()) == []           # nor a provisional file


def test_a_refused_rate_leaves_an_existing_log_file_as_it_was(tmp_path):
    log = tmp_path / "r.csv"
    log.write_text("a file of the user's\n")
    p = _run("realtime", HX, "--rate", 20000, "--duration", 3, "--log", log,
             "--engine", "python", *CALM)
    assert p.returncode == 1 and "cannot hold 20000 Hz" in p.stderr, p.stderr
    assert log.read_text() == "a file of the user's\n"
    assert [f.name for f in tmp_path.iterdir()] == ["r.csv"]


FORGER = r"""
import json, os, socket, struct, sys, time
sys.path.insert(0, os.environ["PYTHONPATH"])
from umodel.realtime import packet as pk
port, seconds = int(sys.argv[1]), float(sys.argv[2])
s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
to = ("127.0.0.1", port)
sent = 0
def send(b):
    global sent
    s.sendto(b, to)
    sent += 1
rng = __import__("random").Random(7)
# the attack of the previous format: one INPUT with seq 2^31-1 and u = [1]
send(struct.pack("<4sBBHIqdd", b"UMRT", 1, 5, 1, 2**31 - 1, -1, 0.0, 0.0)
     + struct.pack("<d", 1.0))
send(pk.encode(pk.HELLO, 1, nonce=rng.getrandbits(64)))        # a session of its own
end = time.monotonic() + seconds
seq = 2**31 - 1
while time.monotonic() < end:
    session, nonce = rng.getrandbits(64), rng.getrandbits(64)
    send(pk.encode(pk.INPUT, seq, [1.0], session=session, nonce=nonce))
    send(pk.encode(pk.READ, seq, session=session, nonce=nonce))
    send(bytes(rng.getrandbits(8) for _ in range(rng.randrange(0, 120))))
    send(pk.encode(pk.INPUT, rng.getrandbits(32), [1.0], session=0, nonce=0))
    seq += 1
    time.sleep(0.01)
print(json.dumps({"sent": sent}))
"""


def _forge(port, seconds):
    return subprocess.run([sys.executable, "-c", FORGER, str(port), str(seconds)], env=ENV,
                          capture_output=True, text=True, timeout=300)


def test_forged_datagrams_from_another_process_do_not_take_the_plant(siso):
    # the loop runs 4 s while another process forges: the takeover of the previous format
    # (seq 2^31-1, u = 1: an RMSE of 1.14 on this plant, computed from u = 1 held), its
    # equivalent with invented sessions, a HELLO of its own, garbage
    srv = Server(siso, 100, 300)
    loop = _umodel("realtime", siso, "--rate", 100, "--duration", 4, "--plant-address",
                   srv.address, "--json", "--max-miss-fraction", 1, *CALM)
    try:
        srv.wait_for("session from")
        forged = _forge(srv.port, 2.0)
        assert forged.returncode == 0, forged.stderr
        sent = json.loads(forged.stdout)["sent"]
        out, err = loop.communicate(timeout=180)
        assert loop.returncode == 0, err
        s = json.loads(out.strip().splitlines()[-1])
        assert s["stop_reason"] is None and not s["diverged"]
        assert s["inputs_rejected"] == 0                # no input of the loop was refused
        assert 0 < s["server_refused_packets"] <= sent  # the loop was told of the forgeries
        assert "refused" in err and "not this loop's" in err
        # 0.063 on virtual time (tests/test_realtime_loop.py's SISO PID); u = 1 held: 1.14
        assert s["rmse"][0] < 0.3
        srv.proc.send_signal(signal.SIGINT)
        stats = srv.stats()
        assert stats["sessions"] == 1                   # the forger's HELLO was refused
        assert stats["inputs"] <= s["inputs_sent"]      # no forged input was applied
        assert stats["refused"] == (stats["malformed"] + stats["foreign"]
                                    + stats["unauthenticated"])
        assert stats["malformed"] > 0 and stats["foreign"] > 0
        assert stats["refused"] <= sent
    finally:
        for p in (loop, srv.proc):
            if p.poll() is None:
                p.kill()
            p.wait(timeout=10)


def test_with_a_key_the_loop_runs_and_a_wrong_or_missing_key_is_refused(siso, tmp_path):
    key, other = tmp_path / "link.key", tmp_path / "other.key"
    key.write_text("a shared secret of the bench, 40 bytes..\n")
    other.write_text("another secret, not the bench's one....\n")
    key.chmod(0o600)
    other.chmod(0o600)
    srv = Server(siso, 100, 300, "--key-file", key)
    try:
        loop = _umodel("realtime", siso, "--rate", 100, "--duration", 3, "--plant-address",
                       srv.address, "--json", "--key-file", key, "--max-miss-fraction", 1,
                       *CALM)
        try:
            srv.wait_for("session from")
            # packets of the key's format, signed with another key, or not signed at all
            with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
                for seq in range(2 ** 31 - 1, 2 ** 31 + 49):
                    s.sendto(pk.encode(pk.INPUT, seq, [1.0], key=b"x" * 32),
                             ("127.0.0.1", srv.port))
                    s.sendto(pk.encode(pk.INPUT, seq, [1.0]), ("127.0.0.1", srv.port))
            out, err = loop.communicate(timeout=180)
        finally:
            if loop.poll() is None:
                loop.kill()
            loop.wait(timeout=10)
        assert loop.returncode == 0, err
        s = json.loads(out.strip().splitlines()[-1])
        assert s["inputs_rejected"] == 0 and s["stop_reason"] is None
        srv.wait_for("session from")                  # the loop's BYE ended its session
        wrong = _run("realtime", siso, "--rate", 100, "--duration", 1, "--plant-address",
                     srv.address, "--key-file", other)
        assert wrong.returncode == 1 and "MAC is wrong" in wrong.stderr, wrong.stderr
        none = _run("realtime", siso, "--rate", 100, "--duration", 1, "--plant-address",
                    srv.address)
        assert none.returncode == 1 and "requires a key" in none.stderr, none.stderr
        srv.proc.send_signal(signal.SIGINT)
        stats = srv.stats()
        assert stats["unauthenticated"] >= 2 and stats["sessions"] == 1
        assert stats["inputs"] <= s["inputs_sent"]
    finally:
        srv.stop()


@pytest.mark.parametrize("controller", [
    '[controller]\ntype = "pid"\n',                        # gains tuned at build time
    '[controller]\ntype = "umodel-imc"\ninverse = "roots"\n',  # not covered by fast
])
def test_engine_fast_is_checked_before_anything_is_built_or_tuned(tmp_path, monkeypatch,
                                                                  capsys, controller):
    import umodel.cli.realtime as rt
    from umodel.cli.main import main

    def no_build(*a, **k):
        raise AssertionError("built (a PID tuned) before the options were checked")
    monkeypatch.setattr(rt, "build", no_build)
    cfg = tmp_path / "c.toml"
    cfg.write_text(SISO_TOML.split("[controller]")[0] + controller)
    rc = main(["realtime", str(cfg), "--rate", "10", "--duration", "10", "--virtual-time",
               "--engine", "fast"])
    err = capsys.readouterr().err
    assert rc == 2 and "--engine" in err and "Traceback" not in err, err
