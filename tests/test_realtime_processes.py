"""The plant server and the real-time loop as separate processes on 127.0.0.1.

Every process is bounded (``--duration`` and a ``timeout``) and killed in a finally.
The machine may be busy: assertions are about behaviour (counts, exit codes, logs), not
about timing figures (those are in benchmarks/realtime_bench.py).
"""

import json
import os
import select
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from umodel.realtime import packet as pk

ROOT = Path(__file__).resolve().parents[1]
HX = str(ROOT / "examples" / "heat_exchanger.toml")
ARM = str(ROOT / "examples" / "robot_arm.toml")
ENV = {**os.environ, "PYTHONPATH": str(ROOT)}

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


def _line_starting(stream, prefix, timeout):
    """The first line of ``stream`` that starts with ``prefix`` ("" if none in time)."""
    deadline = time.monotonic() + timeout
    while True:
        ready, _, _ = select.select([stream], [], [], max(0.0, deadline - time.monotonic()))
        line = stream.readline() if ready else ""
        if not line or line.startswith(prefix):
            return line


class Server:
    """``umodel plant-server`` on a free port; ``address`` once it listens."""

    def __init__(self, config, rate, duration, *extra):
        self.proc = _umodel("plant-server", config, "--address", "udp://127.0.0.1:0",
                            "--rate", rate, "--duration", duration, "--json", *extra)
        # with --json the "listening" line is on stderr (stdout: one JSON object), after
        # a warning if real-time priority was refused
        line = _line_starting(self.proc.stderr, "listening on ", 30)
        if not line.startswith("listening on "):
            self.stop()
            raise RuntimeError(f"server did not start: {line!r} {self.proc.stderr.read()}")
        self.address = line.split()[2]
        self.port = int(self.address.rsplit(":", 1)[1])

    def stats(self, timeout=30):
        out, _ = self.proc.communicate(timeout=timeout)
        return json.loads(out)               # --json: stdout is exactly one object

    def stop(self):
        if self.proc.poll() is None:
            self.proc.kill()
        self.proc.wait(timeout=10)


def _run(*args, timeout=60):
    p = subprocess.run([sys.executable, "-m", "umodel", *map(str, args)], env=ENV,
                       capture_output=True, text=True, timeout=timeout)
    return p


def _summary(p):
    return json.loads(p.stdout.strip().splitlines()[-1])


KEYS = {"samples", "deadline_misses", "period_jitter_us_p50", "period_jitter_us_p99",
        "compute_us_p99", "packets_lost", "stale_samples", "rmse", "diverged"}


def test_loop_against_server_reports_the_contract_keys(tmp_path):
    srv = Server(HX, 200, 8)
    try:
        log = tmp_path / "run.csv"
        p = _run("realtime", HX, "--rate", 200, "--duration", 1.5, "--plant-address",
                 srv.address, "--json", "--log", log, "--max-miss-fraction", 1)
        assert p.returncode == 0, p.stderr
        s = _summary(p)
        assert KEYS <= set(s)
        assert s["samples"] > 0 and s["releases"] == 300 and not s["diverged"]
        assert s["samples"] + s["skipped_releases"] == 300
        rows = np.genfromtxt(log, delimiter=",", names=True)
        assert len(rows) == s["samples"]
        assert np.sum(rows["fresh"]) > 0.5 * s["samples"]  # the plant really answered
    finally:
        srv.stop()


def test_faults_drop_duplicate_reorder_nan_are_survived_and_counted(siso):
    srv = Server(siso, 100, 8, "--drop", 0.1, "--duplicate", 0.2, "--reorder", 0.1,
                 "--nan", 0.1, "--seed", 4)
    try:
        p = _run("realtime", siso, "--rate", 100, "--duration", 2, "--plant-address",
                 srv.address, "--json")
        assert p.returncode == 0, p.stderr
        s = _summary(p)
        assert s["samples"] > 100 and not s["diverged"] and s["stop_reason"] is None
        assert s["packets_lost"] > 0          # dropped (and reordered past the window)
        assert s["rejected_readings"] > 0     # NaN readings never reach the controller
        assert s["late_replies"] > 0          # duplicates and reordered replies ignored
        assert all(np.isfinite(v) for v in s["rmse"])
    finally:
        srv.stop()


def test_delayed_replies_are_late_and_the_input_is_held(siso):
    srv = Server(siso, 100, 8, "--delay-ms", 30, "--delay-fraction", 0.2, "--seed", 2)
    try:
        p = _run("realtime", siso, "--rate", 100, "--duration", 1.5, "--plant-address",
                 srv.address, "--json")
        assert p.returncode == 0, p.stderr
        s = _summary(p)
        assert s["packets_lost"] > 5 and s["stale_samples"] >= s["packets_lost"]
        assert not s["diverged"]
    finally:
        srv.stop()


def test_a_plant_that_stops_answering_stops_the_loop_with_status_1(siso, tmp_path):
    srv = Server(siso, 100, 3.0)  # the server ends after 3 s, the loop wants 10 s
    try:
        log = tmp_path / "l.csv"
        p = _run("realtime", siso, "--rate", 100, "--duration", 10, "--plant-address",
                 srv.address, "--json", "--watchdog-s", 0.3, "--log", log)
        assert p.returncode == 1
        assert "plant stopped answering" in p.stderr and "Traceback" not in p.stderr
        s = _summary(p)
        assert "stopped answering" in s["stop_reason"] and 0 < s["samples"] < 400
        rows = np.genfromtxt(log, delimiter=",", names=True)
        assert len(rows) == s["samples"]
    finally:
        srv.stop()


def test_ctrl_c_applies_safe_state_closes_the_log_and_prints_the_summary(siso, tmp_path):
    srv = Server(siso, 100, 20)
    log = tmp_path / "c.csv"
    loop = _umodel("realtime", siso, "--rate", 100, "--duration", 15, "--plant-address",
                   srv.address, "--json", "--log", log)
    try:
        _wait_for_rows(log, 5)
        loop.send_signal(signal.SIGINT)
        out, err = loop.communicate(timeout=20)
        assert loop.returncode == 130, err
        s = json.loads(out.strip().splitlines()[-1])
        assert s["stop_reason"].startswith("interrupted") and s["samples"] > 0
        text = log.read_text()
        assert text.endswith("\n")
        assert len(text.splitlines()) == s["samples"] + 1
        time.sleep(0.8)  # > the server's 0.5 s watchdog: it holds the safe input itself
        srv.proc.send_signal(signal.SIGINT)
        stats = srv.stats()
        assert stats["inputs"] >= s["samples"]  # every sample wrote, plus the safe state
        assert stats["watchdog_trips"] >= 1
    finally:
        for p in (loop, srv.proc):
            if p.poll() is None:
                p.kill()
            p.wait(timeout=10)


def _wait_for_rows(path, n, timeout=30):
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if path.exists() and path.read_text().count("\n") > n:
            return
        time.sleep(0.05)
    raise AssertionError(f"{path} never had {n} rows")


def test_log_survives_sigkill_up_to_its_last_complete_row(tmp_path):
    log = tmp_path / "k.csv"
    loop = _umodel("realtime", HX, "--rate", 200, "--duration", 20, "--log", log,
                   "--max-miss-fraction", 1)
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
    srv = Server(siso, 100, 3)
    try:
        s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        s.settimeout(2.0)
        bad = [b"", b"garbage", pk.encode(pk.READ, 1)[:-1] + b"",
               pk.encode(pk.OUTPUT, 1, [1.0])[:-4],
               b"UMRT" + bytes([9]) + pk.encode(pk.READ, 1)[5:],
               pk.encode(pk.INPUT, 5, [0.1, 0.2])]  # wrong number of inputs
        for b in bad:
            s.sendto(b, ("127.0.0.1", srv.port))
        s.sendto(pk.encode(pk.READ, 77), ("127.0.0.1", srv.port))
        reply = pk.decode(s.recv(2048))
        assert reply.kind == pk.OUTPUT and reply.seq == 77 and len(reply.values) == 1
        s.close()
        srv.proc.send_signal(signal.SIGINT)
        stats = srv.stats()
        assert stats["malformed"] == len(bad)
    finally:
        srv.stop()


def test_wrong_plant_size_on_the_server_is_a_clear_error(siso):
    srv = Server(siso, 100, 5)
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
])
def test_bad_options_exit_2_without_traceback(siso, args, word):
    p = _run(*[a.format(cfg=siso) for a in args], timeout=30)
    assert p.returncode == 2 and word in p.stderr and "Traceback" not in p.stderr


def test_a_rate_the_loop_cannot_hold_leaves_no_log(tmp_path):
    log = tmp_path / "r.csv"
    # the readable reference step (hundreds of us) cannot hold 20 kHz on any machine; the
    # compiled one (tens of us) sometimes nearly can, so the test pins the engine
    p = _run("realtime", HX, "--rate", 20000, "--duration", 3, "--log", log,
             "--engine", "python", timeout=60)
    assert p.returncode == 1
    assert "cannot hold 20000 Hz" in p.stderr and "Traceback" not in p.stderr
    assert not log.exists()
