"""The fixed-rate loop in-process: the same controller as the simulator, faults, policies.

Runs on a virtual clock (deterministic: a slow controller step advances the virtual clock
by its cost) except where a real clock is the point (the watchdog thread); there the
stall lasts until the watchdog has acted, so no verdict depends on how busy the machine is.
"""

from pathlib import Path

import numpy as np
import pytest

from umodel.config import build, load_config, parse_config
from umodel.realtime import (CsvLogWriter, HardwareSpec, LoopOptions, RateError, RealClock,
                             SimulatedHardware, VirtualClock, log_columns, run_loop,
                             spec_of_plant)
from umodel.simulation import simulate

ROOT = Path(__file__).resolve().parents[1]
HX = ROOT / "examples" / "heat_exchanger.toml"

SISO = {
    "steps": 400, "seed": 1,
    "plant": {"type": "hammerstein", "poly": [[0.0, 1.0, 0.5]], "a": [[[0.6]]],
              "b": [[[0.0]], [[0.4]]], "u_min": [-1.0], "u_max": [1.0]},
    "reference": {"type": "steps", "levels": [[0.3], [0.8], [0.1]], "hold": 100},
}


def _built(steps=400, cfg=None):
    cfg = cfg or load_config(HX)
    return build(cfg.with_overrides(steps=steps))


class _Spy:
    """Wraps a controller, recording what it was handed."""

    def __init__(self, inner):
        self.inner, self.ys, self.thetas = inner, [], []

    def step(self, y, r):
        u, info = self.inner.step(y, r)
        self.ys.append(np.array(y))
        self.thetas.append(np.array(getattr(self.inner, "theta", np.zeros(1))))
        return u, info

    @property
    def diverged(self):
        return getattr(self.inner, "diverged", False)


def _virtual(b, rate=100.0, samples=None, **hw):
    clock = VirtualClock()
    rig = SimulatedHardware(b.plant, clock, hw.pop("plant_rate", rate), noise=b.noise, **hw)
    n = samples or len(b.reference) - 1
    return rig, clock, LoopOptions(rate=rate, samples=n, warmup=b.warmup)


def test_virtual_time_loop_is_the_simulator_sample_for_sample():
    # one controller, two drivers: the loop on virtual time against the in-process plant
    # must apply exactly the inputs simulate() applies (same seeds, same noise)
    b1, b2 = _built(200), _built(200)   # 85 excitation samples, then the closed loop
    sim = simulate(b1.plant, b1.controller, b1.reference, b1.noise, 200, b1.warmup)
    rig, clock, opts = _virtual(b2)
    with rig:
        res = run_loop(rig, b2.controller, b2.reference, opts, clock)
    assert res.samples == 200 and res.deadline_misses == 0 and res.stop_reason is None
    applied = np.array(rig.u_applied[:199])
    np.testing.assert_array_equal(applied, sim.inputs[:199])
    assert not res.diverged


def test_a_horizon_controller_gets_the_schedule_s_preview_as_in_simulation():
    """A receding horizon in the loop sees r(k+1..k+N) of the set-point schedule, as
    simulate() gives it: the same inputs sample for sample, compiled or not, and the
    input moves before a set-point step (the plant's inverse response needs it to)."""
    from umodel.fast import FastIMC
    cfg = parse_config({
        "steps": 240, "seed": 2,
        "plant": {"type": "hammerstein", "poly": [[0.0, 1.0]], "a": [[[0.6]]],
                  "b": [[[1.0]], [[-1.6]]], "u_min": [-1.0], "u_max": [1.0]},
        "reference": {"type": "steps", "levels": [[0.0], [0.4]], "hold": 200},
        "controller": {"horizon": 15, "move_weight": 0.001}})
    for compiled in (False, True):
        b1, b2 = build(cfg), build(cfg)
        c1, c2 = b1.controller, b2.controller
        if compiled:
            c1, c2 = FastIMC.from_reference(c1), FastIMC.from_reference(c2)
        sim = simulate(b1.plant, c1, b1.reference, b1.noise, 240, b1.warmup)
        rig, clock, opts = _virtual(b2)
        with rig:
            res = run_loop(rig, c2, b2.reference, opts, clock)
        assert res.samples == 240 and res.stop_reason is None
        applied = np.array(rig.u_applied[:239])
        np.testing.assert_array_equal(applied, sim.inputs[:239])
        # r(200) is handed over at release 199: the inputs of releases 185-198 move
        # only with preview (0.16 here; without it below 1e-6, as at releases 170-184)
        assert np.max(np.abs(np.diff(applied[170:185, 0]))) < 1e-5
        assert np.max(np.abs(np.diff(applied[185:199, 0]))) > 0.01


def test_stale_readings_never_update_the_model():
    # the loop runs twice as fast as the plant: every other reading repeats a sample index
    b = _built(200)
    spy = _Spy(b.controller)
    rig, clock, opts = _virtual(b, rate=100.0, plant_rate=50.0, samples=200)
    with rig:
        res = run_loop(rig, spy, b.reference, opts, clock)
    assert res.stale_samples == 100 and res.packets_lost == 0
    stale = [i for i, y in enumerate(spy.ys) if np.all(np.isnan(y))]
    assert len(stale) == 100
    for i in stale[1:]:  # the model is untouched by a stale step
        np.testing.assert_array_equal(spy.thetas[i], spy.thetas[i - 1])


def test_lost_readings_hold_the_last_input():
    b = _built(200)
    writes = []
    rig, clock, opts = _virtual(b, samples=200, drop=0.1, rng=np.random.default_rng(3))
    orig = rig._write
    rig._write = lambda u: (writes.append(u.copy()), orig(u))
    spy = _Spy(b.controller)
    with rig:
        res = run_loop(rig, spy, b.reference, opts, clock)
    lost = [i for i, y in enumerate(spy.ys) if np.all(np.isnan(y))]
    assert res.packets_lost == len(lost) > 10
    # writes[0] is the first loop write (no write precedes the loop)
    for i in lost:
        if i > 0:
            np.testing.assert_array_equal(writes[i], writes[i - 1])


def test_nonfinite_readings_are_rejected_and_never_reach_the_parameters():
    b = _built(200)
    spy = _Spy(b.controller)
    rig, clock, opts = _virtual(b, samples=200, nan=0.1, rng=np.random.default_rng(5))
    with rig:
        res = run_loop(rig, spy, b.reference, opts, clock)
    assert res.rejected_readings > 10 and not res.diverged
    assert all(np.all(np.isfinite(t)) for t in spy.thetas)


def test_five_percent_lost_readings_keep_rmse_within_twice_the_fault_free_run():
    # 5% dropped -> runs to the end, not diverged, RMSE within 2x
    # (seeds 1, 2, 11 give ratios 1.01-1.21 on 900 samples)
    cfg = load_config(HX).with_overrides(steps=900)
    b0, b1 = build(cfg), build(cfg)
    rig0, c0, o0 = _virtual(b0, samples=900)
    rig1, c1, o1 = _virtual(b1, samples=900, drop=0.05, rng=np.random.default_rng(11))
    with rig0:
        r0 = run_loop(rig0, b0.controller, b0.reference, o0, c0)
    with rig1:
        r1 = run_loop(rig1, b1.controller, b1.reference, o1, c1)
    assert r1.samples == 900 and r1.stop_reason is None and not r1.diverged
    assert 25 < r1.packets_lost < 75
    assert np.all(np.array(r1.rmse) < 2 * np.array(r0.rmse))


def test_pid_runs_in_the_same_loop():
    cfg = parse_config({**SISO, "controller": {"type": "pid", "kp": 0.5, "ki": 0.2,
                                               "kd": 0.0}})
    b = build(cfg)
    rig, clock, opts = _virtual(b, samples=400, nan=0.05, rng=np.random.default_rng(1))
    with rig:
        res = run_loop(rig, b.controller, b.reference, opts, clock)
    assert res.samples == 400 and not res.diverged and res.rejected_readings > 0
    assert res.rmse[0] < 0.2


def _pid_siso():
    return build(parse_config({**SISO, "controller": {"type": "pid", "kp": 0.5, "ki": 0.2,
                                                      "kd": 0.0}}))


def test_overrun_skips_missed_releases_instead_of_queueing(tmp_path):
    # 50 Hz on the virtual clock; step 5 costs 50 ms (2.5 periods): the releases whose
    # time passed are skipped, none runs twice or late in a burst
    b = _pid_siso()
    clock = VirtualClock()

    class Slow(_Spy):
        def step(self, y, r):
            if len(self.ys) == 5:
                clock.advance(0.05)
            return super().step(y, r)
    rig = SimulatedHardware(b.plant, clock, 50.0)
    log = CsvLogWriter(tmp_path / "l.csv", log_columns(rig.spec))
    with rig:
        res = run_loop(rig, Slow(b.controller), b.reference,
                       LoopOptions(rate=50.0, samples=20), clock, log)
    log.close()
    rows = np.genfromtxt(tmp_path / "l.csv", delimiter=",", names=True)
    releases = rows["release"].astype(int)
    # step 5 starts at 0.10 s and ends at 0.15 s: releases 6 and 7 (0.12, 0.14 s) passed
    assert (res.overruns, res.skipped, res.samples) == (1, 2, 18)
    assert res.samples + res.skipped == res.releases == 20
    assert res.deadline_misses == res.overruns + res.skipped
    assert list(releases) == [0, 1, 2, 3, 4, 5] + list(range(8, 20))
    assert rows["overrun"][5] == 1 and rows["skipped_before"][6] == 2


def test_watchdog_applies_the_safe_state_when_the_loop_stalls():
    import threading
    b = _pid_siso()
    clock = RealClock()
    spec = spec_of_plant(b.plant, safe_input=[-0.5])
    rig = SimulatedHardware(b.plant, clock, 100.0, spec=spec)
    seen = []
    safe_written = threading.Event()
    orig = rig._write

    def write(u):
        seen.append(u.copy())
        if u[0] == -0.5:
            safe_written.set()
        orig(u)
    rig._write = write

    class Stuck(_Spy):
        def step(self, y, r):
            if len(self.ys) == 10:
                # stuck until the watchdog thread has written the safe input (60 s: a
                # bound that only a broken watchdog reaches)
                assert safe_written.wait(60.0)
            return super().step(y, r)
    with rig:
        res = run_loop(rig, Stuck(b.controller), b.reference,
                       LoopOptions(rate=100.0, samples=200, watchdog=1.0), clock)
    assert res.stop_reason.startswith("watchdog")
    # the stall at step 10 fires it (or, on a machine so busy that the loop was not
    # scheduled for a whole second, an earlier stall did: the same path)
    assert res.samples <= 11
    safe_writes = [u for u in seen if u[0] == -0.5]
    assert len(safe_writes) >= 2  # by the watchdog during the stall, then on exit


def test_a_rate_that_cannot_be_held_is_refused():
    b = build(parse_config(SISO))
    clock = VirtualClock()

    class Slow:
        def step(self, y, r):
            clock.advance(0.004)          # a 4 ms step against a 1 ms period
            return np.zeros(1), None
    rig = SimulatedHardware(b.plant, clock, 1000.0)
    with rig, pytest.raises(RateError, match="cannot hold 1000 Hz"):
        run_loop(rig, Slow(), b.reference,
                 LoopOptions(rate=1000.0, samples=3000, check_s=0.2), clock)


class _Rejecting(SimulatedHardware):
    """A rig that reports, from write ``after`` on, each input as rejected."""

    def __init__(self, *a, after=5, refuse_at=None, **kw):
        super().__init__(*a, **kw)
        self.after, self.refuse_at, self.writes = after, refuse_at, 0

    def _write(self, u):
        super()._write(u)
        self.writes += 1
        if self.writes > self.after:
            self.rejected_inputs += 1
        if self.refuse_at is not None and self.writes >= self.refuse_at:
            self.link_error = "the rig refused this loop"


def test_rejected_inputs_past_the_threshold_stop_the_run():
    b = _pid_siso()
    clock = VirtualClock()
    rig = _Rejecting(b.plant, clock, 100.0, after=5)
    with rig:
        res = run_loop(rig, b.controller, b.reference,
                       LoopOptions(rate=100.0, samples=200, max_rejected_inputs=10), clock)
    # writes 6..16 rejected: the 11th rejection (write 16, sample 16) is past 10; the
    # safe-state write on exit is the 12th
    assert res.samples == 16 and res.summary()["inputs_rejected"] == 12
    assert "rejected 11 of this loop's inputs (more than 10)" in res.stop_reason
    assert not res.diverged


def test_a_refused_link_stops_the_run_at_once():
    b = _pid_siso()
    clock = VirtualClock()
    rig = _Rejecting(b.plant, clock, 100.0, after=10 ** 6, refuse_at=3)
    with rig:
        res = run_loop(rig, b.controller, b.reference,
                       LoopOptions(rate=100.0, samples=200), clock)
    assert res.samples == 3 and res.stop_reason.startswith("the rig refused this loop")


def test_a_run_longer_than_the_bound_is_refused():
    from umodel.errors import ConfigError
    from umodel.realtime.loop import MAX_SAMPLES
    b = _pid_siso()
    clock = VirtualClock()
    with SimulatedHardware(b.plant, clock, 100.0) as rig, \
            pytest.raises(ConfigError, match="samples"):
        run_loop(rig, b.controller, b.reference,
                 LoopOptions(rate=100.0, samples=MAX_SAMPLES + 1), clock)


def test_a_provisional_log_leaves_the_path_alone_until_committed(tmp_path):
    path = tmp_path / "run.csv"
    path.write_text("the user's own file\n")
    log = CsvLogWriter(path, ["a", "b"], provisional=True)
    log.add([1, 2.5])
    log.flush()
    assert path.read_text() == "the user's own file\n" and not log.committed
    log.discard()                                        # a refused run: nothing changes
    assert path.read_text() == "the user's own file\n"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["run.csv"]
    log = CsvLogWriter(path, ["a", "b"], provisional=True)
    log.add([1, 2.5])
    log.commit()                                         # the rate held: it takes the path
    log.add([2, 3.5])
    log.close()
    assert path.read_text() == "a,b\n1,2.5\n2,3.5\n"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["run.csv"]


def test_the_loop_commits_its_log_once_the_rate_held(tmp_path):
    b = _pid_siso()
    clock = VirtualClock()
    path = tmp_path / "run.csv"
    path.write_text("old\n")
    rig = SimulatedHardware(b.plant, clock, 100.0)
    log = CsvLogWriter(path, log_columns(rig.spec), provisional=True)
    seen = []

    class Peek(_Spy):
        def step(self, y, r):
            seen.append(log.committed)
            return super().step(y, r)
    with rig:
        run_loop(rig, Peek(b.controller), b.reference,
                 LoopOptions(rate=100.0, samples=150, check_s=1.0), clock, log)
    # releases 0..99 run before the check at k = 100, the rest after it
    assert seen[:100] == [False] * 100 and all(seen[100:])
    log.close()
    assert len(np.genfromtxt(path, delimiter=",", names=True)) == 150


def test_spec_checks_sizes_and_limits():
    from umodel.errors import ConfigError
    with pytest.raises(ConfigError, match="safe_input"):
        HardwareSpec(1, 1, [0.0], [1.0], [2.0])
    with pytest.raises(ConfigError, match="u_min"):
        HardwareSpec(1, 2, [0.0], [1.0], [0.0])


def test_writes_are_clamped_and_nonfinite_inputs_become_safe():
    b = _built(10)
    rig = SimulatedHardware(b.plant, VirtualClock(), 1.0)
    with rig:
        assert np.array_equal(rig.write([5.0, -5.0]), rig.spec.u_max * [1, 0] + rig.spec.u_min * [0, 1])
        np.testing.assert_array_equal(rig.write([np.nan, 0.5]),
                                      [rig.spec.safe_input[0], 0.5])


def test_hammerstein_imc_survives_lost_and_nonfinite_readings():
    b = build(parse_config(SISO))          # default U-model IMC on a SISO Hammerstein plant
    spy = _Spy(b.controller)
    rig, clock, opts = _virtual(b, samples=300, nan=0.05, drop=0.05,
                                rng=np.random.default_rng(0))
    with rig:
        res = run_loop(rig, spy, b.reference, opts, clock)
    assert res.samples == 300 and not res.diverged and res.stop_reason is None
    assert res.packets_lost > 0 and res.rejected_readings > 0
    assert all(np.all(np.isfinite(t)) for t in spy.thetas)
    assert np.isfinite(res.rmse[0])


def test_realtime_engines_pick_the_compiled_step_and_its_specialised_form():
    """--engine fast-specialised gives the compiled twin on the kernels specialised on the
    model's shape (a fresh controller: state and rng untouched by the warm-up step)."""
    from umodel.cli.realtime import _controller_for
    from umodel.fast import FastIMC
    from umodel.fast import kernels as K
    cfg = load_config(str(HX))
    fast = _controller_for(build(cfg), "fast")
    spec = _controller_for(build(cfg), "fast-specialised")
    assert isinstance(fast, FastIMC) and isinstance(spec, FastIMC)
    assert fast._step is K.imc_step and spec.specialised and spec._step is not K.imc_step
    assert fast.t == spec.t == 0
    b = build(cfg)
    y = b.plant.output(b.plant.initial_state())
    assert np.array_equal(fast.step(y, b.reference[1])[0], spec.step(y, b.reference[1])[0])
    assert _controller_for(build(cfg), "python") is not None


def test_realtime_says_when_it_compiles_the_kernels_before_the_loop(monkeypatch):
    """A first use compiles before the first deadline: one line says so (the generic
    kernels through ``prepare``, the specialised ones by their own estimate); once the
    cache holds them, nothing is said. The cache is taken as empty here (monkeypatched);
    the kernels themselves load from it or compile."""
    import importlib
    from umodel.cli.realtime import _controller_for
    P = importlib.import_module("umodel.fast.prepare")
    spec = importlib.import_module("umodel.fast.specialise")
    cfg = load_config(str(HX))
    _controller_for(build(cfg), "fast-specialised")     # compiled (or loaded) here
    _controller_for(build(cfg), "fast")
    said = []
    _controller_for(build(cfg), "fast-specialised", said.append)
    _controller_for(build(cfg), "fast", said.append)
    assert said == []                                # the cache holds them now
    monkeypatch.setattr(P, "is_cached", lambda name: False)
    monkeypatch.setattr(P, "_cpus", lambda: 1)
    _controller_for(build(cfg), "fast", said.append)
    # the default controller may hand over live: the horizon's kernel compiles up front
    est = P.COMPILE_ESTIMATE_S
    assert said == [f"compiling the controller kernels once, about "
                    f"{est['imc_step'] + est['solve_s'] + est['horizon_s']} s "
                    f"(cached for later runs)"]
    said.clear()
    monkeypatch.setattr(spec, "is_cached", lambda *shape: False)
    _controller_for(build(cfg), "fast-specialised", said.append)
    assert said == [f"compiling the kernels specialised on this model's shape once, about "
                    f"{spec.COMPILE_ESTIMATE_S} s (cached for later runs)",
                    # and the generic ones a hand-over that grows the model goes on on
                    f"compiling the controller kernels once, about "
                    f"{est['imc_step'] + est['solve_s'] + est['horizon_s']} s "
                    f"(cached for later runs)"]
