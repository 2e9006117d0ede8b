"""The fixed-rate loop in-process: the same controller as the simulator, faults, policies.

Runs on a virtual clock (deterministic) except where a real clock is the point (skip
policy, watchdog); those use slow rates and assert only what timing noise cannot change.
"""

import time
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
    # issue 4, "numbers": 5% dropped -> runs to the end, not diverged, RMSE within 2x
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


def test_overrun_skips_missed_releases_instead_of_queueing(tmp_path):
    # real clock, 50 Hz; one step takes 50 ms (2.5 periods): releases whose time passed
    # are skipped, none runs twice or late in a burst
    b = build(parse_config({**SISO, "controller": {"type": "pid", "kp": 0.5, "ki": 0.2,
                                                   "kd": 0.0}}))

    class Slow(_Spy):
        def step(self, y, r):
            if len(self.ys) == 5:
                time.sleep(0.05)
            return super().step(y, r)
    clock = RealClock()
    rig = SimulatedHardware(b.plant, clock, 50.0)
    log = CsvLogWriter(tmp_path / "l.csv", log_columns(rig.spec))
    with rig:
        res = run_loop(rig, Slow(b.controller), b.reference,
                       LoopOptions(rate=50.0, samples=20, watchdog=5.0), clock, log)
    log.close()
    rows = np.genfromtxt(tmp_path / "l.csv", delimiter=",", names=True)
    releases = rows["release"].astype(int)
    assert res.overruns >= 1 and res.skipped >= 2
    assert res.samples + res.skipped == res.releases == 20
    assert res.deadline_misses == res.overruns + res.skipped
    assert np.all(np.diff(releases) >= 1)            # no release ran twice
    assert np.any(np.diff(releases) >= 3)            # the ones that passed were skipped


def test_watchdog_applies_the_safe_state_when_the_loop_stalls():
    b = build(parse_config({**SISO, "controller": {"type": "pid", "kp": 0.5, "ki": 0.2,
                                                   "kd": 0.0}}))
    clock = RealClock()
    spec = spec_of_plant(b.plant, safe_input=[-0.5])
    rig = SimulatedHardware(b.plant, clock, 100.0, spec=spec)
    seen = []
    orig = rig._write
    rig._write = lambda u: (seen.append((time.monotonic(), u.copy())), orig(u))

    class Stuck(_Spy):
        def step(self, y, r):
            if len(self.ys) == 10:
                time.sleep(0.6)
            return super().step(y, r)
    with rig:
        res = run_loop(rig, Stuck(b.controller), b.reference,
                       LoopOptions(rate=100.0, samples=200, watchdog=0.2), clock)
    assert res.stop_reason.startswith("watchdog")
    assert res.samples == 11
    safe_writes = [u for _, u in seen if u[0] == -0.5]
    assert len(safe_writes) >= 2  # by the watchdog during the stall, then on exit


def test_a_rate_that_cannot_be_held_is_refused():
    b = build(parse_config(SISO))

    class Slow:
        def step(self, y, r):
            time.sleep(0.004)
            return np.zeros(1), None
    clock = RealClock()
    rig = SimulatedHardware(b.plant, clock, 1000.0)
    with rig, pytest.raises(RateError, match="cannot hold 1000 Hz"):
        run_loop(rig, Slow(), b.reference,
                 LoopOptions(rate=1000.0, samples=3000, check_s=0.2, watchdog=5.0), clock)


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
    assert fast._K is K and spec.specialised and spec._K is not K
    assert fast.t == spec.t == 0
    b = build(cfg)
    y = b.plant.output(b.plant.initial_state())
    assert np.array_equal(fast.step(y, b.reference[1])[0], spec.step(y, b.reference[1])[0])
    assert _controller_for(build(cfg), "python") is not None
