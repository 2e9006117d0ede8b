"""The serial adapter through a pseudo-terminal pair, with a board emulated on the far end.

The emulated board speaks the ASCII line protocol of :mod:`umodel.realtime.adapters` and
runs the plant one sample per read request (the board's own clock does not matter here:
the point is the line protocol, the seq matching and the rejection of bad lines). The loop
runs on a virtual clock with a long read timeout, so every request gets its line and the
counts are exact however busy the machine is.
"""

import os
import threading
import time
import tty

import numpy as np
import pytest

from umodel.config import build, parse_config
from umodel.realtime import (LoopOptions, SerialHardware, VirtualClock, run_loop,
                             spec_of_plant)

pytest.importorskip("serial")

SISO = {
    "steps": 200, "seed": 1,
    "plant": {"type": "hammerstein", "poly": [[0.0, 1.0, 0.5]], "a": [[[0.6]]],
              "b": [[[0.0]], [[0.4]]], "u_min": [-1.0], "u_max": [1.0]},
    "reference": {"type": "steps", "levels": [[0.3], [0.8]], "hold": 100},
    "controller": {"type": "pid", "kp": 0.5, "ki": 0.2, "kd": 0.0},
}


class Board(threading.Thread):
    """A fake microcontroller on the master side of a pty."""

    def __init__(self, fd, plant, garbage_every=0, nan_every=0):
        super().__init__(daemon=True)
        self.fd, self.plant = fd, plant
        self.garbage_every, self.nan_every = garbage_every, nan_every
        self.state, self.k, self.u = plant.initial_state(), 0, plant.rest_input()
        self.inputs, self.stop = [], threading.Event()

    def run(self):
        buf = b""
        while not self.stop.is_set():
            try:
                chunk = os.read(self.fd, 4096)
            except OSError:
                return
            buf += chunk
            while b"\n" in buf:
                line, buf = buf.split(b"\n", 1)
                self.handle(line.split())

    def handle(self, parts):
        if not parts:
            return
        if parts[0] == b"R":
            self.state = self.plant.step(self.state, self.u)
            self.k += 1
            y = self.plant.output(self.state)
            if self.garbage_every and self.k % self.garbage_every == 0:
                os.write(self.fd, b"Y this is not a number\n")
            if self.nan_every and self.k % self.nan_every == 0:
                y = np.full_like(y, np.nan)
            os.write(self.fd, ("Y %s %d %s\n" % (parts[1].decode(), self.k,
                                                 " ".join("%.17g" % v for v in y))).encode())
        elif parts[0] == b"U":
            self.u = np.array([float(v) for v in parts[2:]])
            self.inputs.append(self.u)


def _wait_for(done, timeout=30.0):
    end = time.monotonic() + timeout
    while not done():
        assert time.monotonic() < end, "the board never got every line"
        time.sleep(0.01)


@pytest.fixture
def pty_board():
    master, slave = os.openpty()
    tty.setraw(master)
    built = build(parse_config(SISO))
    boards = []

    def make(**kw):
        b = Board(master, built.plant, **kw)
        b.start()
        boards.append(b)
        return b, os.ttyname(slave), built
    yield make
    for b in boards:
        b.stop.set()
    os.close(slave)
    os.close(master)


def test_loop_runs_through_a_pseudo_terminal(pty_board):
    board, port, built = pty_board(garbage_every=25, nan_every=40)
    safe = [-0.25]
    hw = SerialHardware(port, spec_of_plant(built.plant, safe_input=safe))
    with hw:
        res = run_loop(hw, built.controller, built.reference,
                       LoopOptions(rate=100.0, samples=150, read_timeout=30.0),
                       VirtualClock())
    _wait_for(lambda: len(board.inputs) >= 151)   # the loop's 150 inputs and the safe one
    assert res.stop_reason is None and not res.diverged
    assert res.samples == 150 and res.packets_lost == 0
    assert hw.malformed == 6                  # the garbage lines (reads 25, 50, ..., 150)
    assert res.rejected_readings == 3         # NaN readings (reads 40, 80, 120) rejected
    assert res.rmse[0] is not None and res.rmse[0] < 0.3
    np.testing.assert_allclose(board.inputs[-1], safe)  # the safe state is the last word
    assert all(np.all((u >= -1) & (u <= 1)) for u in board.inputs)


def test_a_board_that_does_not_answer_is_lost_not_hung(pty_board):
    master, slave = os.openpty()
    try:
        built = build(parse_config(SISO))
        hw = SerialHardware(os.ttyname(slave), spec_of_plant(built.plant))
        with hw:
            t0 = time.monotonic()
            assert hw.read(0.05) is None
            assert time.monotonic() - t0 < 20.0 and hw.lost == 1   # lost, not hung
    finally:
        os.close(slave)
        os.close(master)


def test_a_port_that_does_not_exist_is_a_clear_error():
    from umodel.realtime import HardwareError
    built = build(parse_config(SISO))
    with pytest.raises(HardwareError, match="cannot open serial port"):
        SerialHardware("/dev/no-such-port", spec_of_plant(built.plant)).open()


def test_loop_url_echo_is_counted_as_malformed_and_the_read_times_out():
    # pyserial's loop:// echoes every write: the board "answers" with our own request
    built = build(parse_config(SISO))
    hw = SerialHardware("loop://", spec_of_plant(built.plant))
    with hw:
        assert hw.read(0.05) is None
    assert hw.malformed >= 1 and hw.lost == 1
