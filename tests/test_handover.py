"""The supervisor's hand-over to the receding horizon (S4, umodel/control/supervisor.py):
its window, the same sample found in a recorded run, and the engines' agreement."""

from dataclasses import replace

import numpy as np
import pytest

from umodel.config import parse_config
from umodel.control.supervisor import HandoverWatch, SupervisorOptions, handover_at
from umodel.engine import run
from umodel.errors import ConfigError

LIMITS = (np.array([-1.0]), np.array([1.0]))


def watch(window=4, tol=0.1):
    return HandoverWatch(window, tol, *LIMITS)


def feed(w, samples, u_before=0.3):
    """``samples``: (input ``U(t-1)``, error) pairs, ``U(t-2)`` the input before (the
    first: ``u_before``), the set point 0 and the output range 1, so that the error of
    (S1) is the output itself."""
    out, u2 = [], u_before
    for u, e in samples:
        out.append(w.observe(np.array([e]), np.array([0.0]), np.array([1.0]),
                             np.array([u]), np.array([u2])))
        u2 = u
    return out


def test_fires_when_half_the_window_is_on_a_limit_and_the_mean_error_is_large():
    # S4 by hand: window 4, on a limit at samples 2 and 4 (2 of 4), mean error 0.2 > 0.1;
    # not before the window is full
    assert feed(watch(), [(0.0, 0.2), (1.0, 0.2), (0.5, 0.2), (-1.0, 0.2)]) \
        == [False, False, False, True]


@pytest.mark.parametrize("samples,u_before", [
    ([(0.0, 0.5), (0.2, 0.5), (0.5, 0.5), (-1.0, 0.5)], 0.3),     # 1 of 4 on a limit
    ([(1.0, 0.1), (0.9, 0.1), (1.0, 0.1), (0.9, 0.1)], 0.9),      # mean error = tolerance
    ([(1.0, 0.9)] * 8, 1.0),    # resting on a limit (pinned, S2): the supervisor's S3
    ([(0.3, 0.0), (-0.3, 0.0)] * 4, -0.3),  # moves of 0.3 of the range: below CHATTER
])
def test_does_not_fire_on_a_loop_that_is_off_its_limits_tracks_or_is_pinned(samples,
                                                                            u_before):
    assert not any(feed(watch(), samples, u_before=u_before))


def feed_unreachable(w, samples, u_before):
    """``feed`` with every target out of reach (the best-effort input)."""
    out, u2 = [], u_before
    for u, e in samples:
        out.append(w.observe(np.array([e]), np.array([0.0]), np.array([1.0]),
                             np.array([u]), np.array([u2]), True))
        u2 = u
    return out


@pytest.mark.parametrize("u, errors, fires", [
    (0.4, [0.5] * 8, True),                         # resting inside the limits, stuck
    (0.4, [0.5, 0.45, 0.42, 0.4] * 2, True),        # above 0.8 of 0.5: no progress
    (0.4, [0.5 * 0.9 ** k for k in range(8)], False),   # shrinking: the plant follows
    (1.0, [0.5] * 8, False),                        # resting on a limit: S3's case
])
def test_a_best_effort_input_held_inside_the_limits_enters_unless_the_error_shrinks(
        u, errors, fires):
    """A pinned loop whose target is out of reach with its input inside the limits (the
    model's own extremum) counts towards S4 while its error stays above PROGRESS (0.8)
    of its value when the loop was pinned; on a limit, or with the error shrinking
    below that, it stays out of the window as before."""
    from umodel.control.supervisor import PROGRESS
    assert PROGRESS == 0.8
    out = feed_unreachable(watch(), list(zip([u] * 8, errors)), u_before=u)
    assert any(out) == fires
    if fires:
        assert out.index(True) == 3            # the window of 4 full at the 4th sample


def test_the_window_slides():
    # four tracking samples on and just off a limit (half of them on it), then large
    # errors: it fires once the mean of the last four exceeds 0.1 (0.4 / 4 at the fifth
    # sample is not above it; 0.8 / 4 at the sixth is)
    out = feed(watch(), [(1.0, 0.0), (0.9, 0.0)] * 2 + [(1.0, 0.4), (0.9, 0.4)],
               u_before=0.9)
    assert out == [False] * 5 + [True]


def test_fires_when_the_inverse_chatters_whatever_the_error():
    # S5: moves from 0.8 to -0.8 and back, 1.6 of the input's range of 2 = 0.8 of it,
    # every sample, off the limits, with no tracking error: above CHATTER (0.35) once the
    # window of 4 is full
    from umodel.control.supervisor import CHATTER
    assert CHATTER == 0.35
    assert feed(watch(), [(0.8, 0.0), (-0.8, 0.0)] * 3, u_before=-0.8) \
        == [False, False, False, True, True, True]


def watched(options, Y, U, R, ex, rej, n0, lo, hi, unreachable=None):
    """handover_at's reference: the controller's watch, one sample after another, with
    the controller's U(t-1), U(t-2) (held across a rejected sample) and whether the
    inverse held U(t-1)'s target out of reach."""
    start = Y[:n0][~rej[:n0]]
    y_range = (np.ptp(start, axis=0) if len(start) else np.zeros(Y.shape[1]))
    y_range = np.where(y_range > 0, y_range, 1.0)
    w = HandoverWatch.of(options, lo, hi)
    unr = np.zeros(len(Y), bool) if unreachable is None else unreachable
    prev = prev2 = None
    prev_unr = False
    for t in range(len(Y)):
        if rej[t]:
            continue
        if t >= n0 and prev2 is not None:
            if ex[t - 1]:
                w.pause()
            elif w.observe(Y[t], R[t], y_range, prev, prev2, prev_unr):
                return t
        prev, prev2, prev_unr = U[t], prev, bool(unr[t])
    return None


@pytest.mark.parametrize("seed", range(40))
def test_handover_at_on_a_record_is_the_watch_sample_by_sample(seed):
    """Random records with inputs that rest on, bang between and leave the limits,
    excitation bursts and rejected samples: the vectorised search finds the sample the
    sequential watch does (or none where it finds none)."""
    g = np.random.default_rng(seed)
    T, p, m = 400, 2, 2
    lo, hi = np.array([-1.0, 0.0]), np.array([1.0, 2.0])
    levels = g.choice([0, 1, 2], size=(T // 8, m), p=[0.3, 0.3, 0.4])
    U = np.repeat(np.where(levels == 0, lo, np.where(levels == 1, hi,
                                                     g.uniform(lo, hi, (T // 8, m)))), 8, 0)
    U[g.random(T) < 0.2] = g.uniform(lo, hi, (1, m))       # moves inside the limits
    Y = np.cumsum(g.normal(0, 0.05, (T, p)), axis=0)
    R = Y + g.normal(0, g.uniform(0.02, 0.3), (T, p))
    ex = g.random(T) < 0.02
    ex[:30] = True
    rej = g.random(T) < 0.03
    opts = SupervisorOptions(handover_window=int(g.integers(10, 60)),
                             tolerance=float(g.uniform(0.05, 0.4)))
    Y[rej] = np.nan
    want = watched(opts, Y, U, R, ex, rej, 30, lo, hi)
    assert handover_at(opts, Y, U, R, ex, rej, 30, lo, hi) == want
    # targets out of reach, in runs of samples (a best-effort input held inside the
    # limits, pinned or not): the same sample again
    unr = np.repeat(g.random(T // 10) < 0.5, 10)
    for o in (opts, replace(opts, handover_held=False)):
        want = watched(o, Y, U, R, ex, rej, 30, lo, hi, unr)
        assert handover_at(o, Y, U, R, ex, rej, 30, lo, hi, unreachable=unr) == want


@pytest.mark.parametrize("swing, chatter, fires", [(0.8, 0.35, True), (0.36, 0.35, True),
                                                   (0.34, 0.35, False), (0.3, 0.35, False),
                                                   (0.8, 0.0, False)])
def test_handover_at_finds_the_chatter_the_watch_finds(swing, chatter, fires):
    """S5 on a record with no tracking error and no input on a limit: inputs swinging by
    ``swing`` of their range every sample hand over (0.8 > handover_chatter = 0.35) or
    not (0.3; or with handover_chatter = 0, S5 off), at the same sample for the
    vectorised search as for the watch."""
    T, n0 = 300, 30
    lo, hi = np.array([-1.0, 0.0]), np.array([1.0, 4.0])     # ranges 2 and 4
    mid, half = (lo + hi) / 2, swing * (hi - lo) / 2       # each moves swing of its range
    U = mid + half * np.where(np.arange(T) % 2 == 0, 1.0, -1.0)[:, None]
    Y = np.zeros((T, 2))
    Y[:n0] = np.linspace(-1, 1, n0)[:, None]          # the start-up's output range: 2
    ex, rej = np.arange(T) < n0, np.zeros(T, bool)
    opts = SupervisorOptions(handover_window=50, handover_chatter=chatter)
    want = watched(opts, Y, U, Y, ex, rej, n0, lo, hi)
    assert (want is not None) == fires
    assert handover_at(opts, Y, U, Y, ex, rej, n0, lo, hi) == want
    if fires:      # the window is full at its 50th sample: t = n0 + 1, ..., n0 + 50
        assert want == n0 + 50


#: a SISO Hammerstein plant with a zero at z = 2 (b0 + b1 z^-1, b0 = -0.5, b1 = 1.0): its
#: one-step inverse drives the input the wrong way
NMP = {"type": "hammerstein", "poly": [[0.0, 1.0, 0.2]], "a": [[[0.8]]],
       "b": [[[-0.5]], [[1.0]]], "u_min": [-1.0], "u_max": [1.0], "noise_snr_db": 30}


def nmp_config(**controller):
    return parse_config({"steps": 500, "seed": 0, "plant": dict(NMP),
                         "reference": {"type": "reachable-steps", "hold": 200},
                         "controller": {"supervisor_handover": 10, **controller}})


def rmse(res, window):
    return float(np.sqrt(np.mean((res.reference[window] - res.output[window]) ** 2)))


def test_a_compiled_run_that_hands_over_is_run_again_compiled_and_agrees_with_python():
    from umodel.config.run import build
    from umodel.fast import FastIMC, simulate_fast
    cfg = nmp_config()
    notes = []
    res = run(cfg, engine="auto", notify=notes.append)
    at = res.info["handover_at"]
    assert res.summary()["handover_at"] == at and res.info["horizon"] == 10
    assert not any("Python reference engine" in n for n in notes)
    # the compiled record alone, searched for S4, gives the sample the Python controller
    # hands over at
    b = build(cfg)
    ctrl = FastIMC.from_reference(b.controller, info=False)
    rec = simulate_fast(b.plant, ctrl, b.reference, b.noise, cfg.steps, b.warmup)
    assert "handover_at" not in rec.info
    assert handover_at(ctrl.config.supervisor, rec.measured, rec.inputs, rec.reference,
                       rec.flags["exciting"], rec.flags["rejected"], ctrl.n_excitation,
                       ctrl.u_min, ctrl.u_max, unreachable=rec.flags["unreachable"]) == at
    # the records agree before the hand-over (the same bits), and from 20 samples after
    # it the horizon tracks where the one-step inverse did not (RMSE 0.025 against 1.55)
    np.testing.assert_array_equal(res.inputs[:at], rec.inputs[:at])
    after = slice(at + 20, None)
    assert rmse(res, after) < 0.1 * rmse(rec, after)
    # the Python engine hands over at the same sample, and its run is the compiled one
    # to rounding (umodel/fast/horizon.py: the same arithmetic, summed in another order)
    ref = run(cfg, engine="python")
    assert ref.info["handover_at"] == at
    np.testing.assert_allclose(res.inputs, ref.inputs, rtol=0, atol=1e-7)
    np.testing.assert_allclose(res.output, ref.output, rtol=0, atol=1e-7)


def test_off_the_compiled_run_stands_and_fast_runs_a_hand_over():
    res = run(nmp_config(supervisor_handover=0), engine="fast")
    assert "handover_at" not in res.summary()
    assert "handover_at" in run(nmp_config(), engine="fast").summary()


def test_a_hand_over_of_a_model_the_compiled_horizon_does_not_cover_runs_on_python():
    """An RBF part in A_0: the compiled one-step run, then the Python engine from the
    start, with one line saying so; "fast" refuses it."""
    cfg = nmp_config(a0="arx+rbf", rbf_neurons=3)
    notes = []
    res = run(cfg, engine="auto", notify=notes.append)
    assert "handover_at" in res.summary()
    assert any("Python reference engine from the start" in n for n in notes)
    with pytest.raises(ConfigError, match="hands over to the receding horizon"):
        run(cfg, engine="fast")


@pytest.mark.parametrize("estimator, rate", [("lms", 0.05), ("nlms", 0.5), ("eq38", 0.95),
                                             ("eq36", 0.5)])
def test_the_paper_s_lms_loops_do_not_hand_over(estimator, rate):
    """Only RLS hands over (umodel.control.imc.hands_over): the plant that hands over
    above, with the LMS rules, stays on the one-step inverse (no watch, so no preview),
    and so may run on "fast", to its last sample."""
    from umodel.config.run import build
    from umodel.control.imc import hands_over
    cfg = nmp_config(estimator=estimator, learning_rate=rate)
    ctrl = build(cfg).controller
    assert not hands_over(ctrl.config) and ctrl.preview_length == 0
    rls = build(nmp_config()).controller
    assert hands_over(rls.config) and rls.preview_length == 10
    res = run(cfg, engine="fast")
    assert "handover_at" not in res.summary()
    assert res.steps == cfg.steps


def test_the_heat_exchanger_does_not_hand_over():
    from umodel.config import load_config
    from pathlib import Path
    cfg = load_config(Path(__file__).resolve().parents[1] / "examples" / "heat_exchanger.toml")
    res = run(cfg, engine="fast")      # "fast" would refuse a hand-over
    assert "handover_at" not in res.summary()


def test_handover_at_ignores_a_disabled_supervisor():
    Y, no = np.zeros((10, 1)), np.zeros(10, bool)
    assert handover_at(SupervisorOptions(enabled=False), Y, Y, Y, no, no, 2,
                       *LIMITS) is None
    assert handover_at(SupervisorOptions(handover=0), Y, Y, Y, no, no, 2, *LIMITS) is None


def test_the_summary_of_a_run_that_hands_over_says_what_to_try():
    """umodel simulate's human summary: the hand-over's sample and N, why the one-step
    inverse gave way, and the horizon from the start as what to try."""
    import contextlib
    import io
    from umodel.cli.simulate import print_summary
    cfg = nmp_config()
    s = run(cfg, engine="auto").summary()
    buf = io.StringIO()
    with contextlib.redirect_stdout(buf):
        print_summary(s, cfg)
    text = buf.getvalue()
    assert (f"handed over to the receding horizon (N = 10) at step "
            f"{s['handover_at']}") in text
    assert "the one-step inverse kept an input on a limit or its target out of reach" in text
    assert "[controller] horizon" in text and "docs/results-literature.md" in text
