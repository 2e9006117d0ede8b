"""The input lags chosen at the hand-over (S6 of umodel/control/supervisor.py): the
choice on data whose delay is known, the data both engines take it on, the compiled
record grown by name, and the engines' agreement on a plant with dead time."""

import numpy as np
import pytest

from umodel.config import parse_config
from umodel.control.structure import (_lag_columns, grow_input_lags, regressor_matrix,
                                      replay)
from umodel.control.supervisor import HANDOVER_DATA, HANDOVER_GUARD, handover_data
from umodel.engine import run
from umodel.model import A0Spec, UModel

#: y(t) = 1.2 y(t-1) - 0.4 y(t-2) + 0.15 x(t-2) + 0.05 x(t-3), x(t) = N(u(t-1)): u(t) first
#: moves y(t+3), two samples later than the one-step inverse assumes (the plant
#: HammersteinDeadTime of benchmarks/dead_time_plants.py, d = 2, as a built-in plant)
DEAD_TIME = {"type": "hammerstein", "poly": [[0.0, 1.0, 0.5, -0.1]],
             "a": [[[1.2]], [[-0.4]]], "b": [[[0.0]], [[0.0]], [[0.15]], [[0.05]]],
             "u_min": [0.0], "u_max": [2.0], "noise_snr_db": 30}


def arx(nb, p=1, m=1, degree=3, na=2):
    return UModel(p, m, degree, A0Spec("arx", na, nb))


def delayed_data(delay, T=600, seed=0, noise=0.01):
    """A linear plant ``y(t+1) = 0.6 y(t) + u(t - delay)`` under a random staircase,
    with output noise: its ``U(t)`` first moves ``y(t + 1 + delay)``."""
    rng = np.random.default_rng(seed)
    U = np.repeat(rng.uniform(-1, 1, T // 5 + 1), 5)[:T, None]
    Y = np.zeros((T + 1, 1))
    for t in range(T):
        u = U[t - delay, 0] if t - delay >= 0 else 0.0
        Y[t + 1, 0] = 0.6 * Y[t, 0] + u
    return Y + noise * rng.standard_normal(Y.shape), U


def test_the_candidates_regressors_are_columns_of_the_longest():
    # _lag_columns against each candidate's own regressor matrix (Eq. 14-15), 2x2
    rng = np.random.default_rng(1)
    Y, U = rng.standard_normal((41, 2)), rng.uniform(-1, 1, (40, 2))
    longest = arx(6, p=2, m=2)
    Phi = regressor_matrix(longest, Y, U, np.zeros(2), None)
    for nb in range(0, 7):
        np.testing.assert_array_equal(Phi[:, _lag_columns(longest, nb)],
                                      regressor_matrix(arx(nb, p=2, m=2), Y, U,
                                                       np.zeros(2), None))


@pytest.mark.parametrize("delay", [2, 3, 5])
def test_the_lags_grow_to_cover_a_known_delay(delay):
    # y(t+1) depends on U(t - delay), which the regressor has from `delay` input lags on
    # (u_hist holds U(t-1), U(t-2), ...): fewer cannot predict it. With noise in the
    # past outputs one more input lag may predict a little better (the ARX fit of a plant
    # with output noise is biased, and the lag makes up part of it: 7.2e-5 against
    # 8.3e-5 for a delay of 2)
    Y, U = delayed_data(delay)
    choice = grow_input_lags(arx(1), Y, U, np.zeros(1), None, 8, HANDOVER_GUARD)
    assert choice.model.a0.nb in (delay, delay + 1)
    table = dict((d["input_lags"], v) for d, v in choice.table)
    assert table[delay] < 0.01 * table[delay - 1]


def test_the_model_stays_without_a_delay_and_never_shortens():
    Y, U = delayed_data(0)
    assert grow_input_lags(arx(1), Y, U, np.zeros(1), None, 8, HANDOVER_GUARD).model \
        == arx(1)
    # only longer memories are candidates: a model with more lags than the data need
    choice = grow_input_lags(arx(4), Y, U, np.zeros(1), None, 8, HANDOVER_GUARD)
    assert choice.model == arx(4)
    assert min(d["input_lags"] for d, _ in choice.table) == 4


def test_the_data_are_the_last_samples_after_the_last_rejected_reading():
    T = HANDOVER_DATA + 500
    Y = np.arange(T, dtype=float)[:, None]
    U = -np.arange(T, dtype=float)[:, None]
    rej = np.zeros(T, bool)
    y, u, before = handover_data(Y, U, rej, 100, np.array([7.0]))
    np.testing.assert_array_equal(y[:, 0], np.arange(101))
    np.testing.assert_array_equal(u[:, 0], -np.arange(100))
    assert before[0] == 7.0                       # the input before the run
    y, u, before = handover_data(Y, U, rej, T - 1, np.array([7.0]))
    assert y.shape[0] == HANDOVER_DATA + 1 and y[0, 0] == T - 1 - HANDOVER_DATA
    assert before[0] == U[T - 2 - HANDOVER_DATA, 0]
    rej[60] = True                                # the window starts after it
    y, u, before = handover_data(Y, U, rej, 100, np.array([7.0]))
    assert y[0, 0] == 61 and u.shape[0] == 39 and before[0] == U[60, 0]


def test_the_grown_record_has_the_replay_and_keeps_every_other_field():
    from umodel.control.imc import IMCConfig
    from umodel.fast import record as R
    from umodel.fast.layout import grow_controller, pack_controller
    cfg = IMCConfig(estimator="rls")
    small, big = arx(1), arx(4)
    S, I = pack_controller(small, cfg, [0.0], [2.0], np.random.default_rng(3),
                           handover_at=50)
    S[R.FLOAT_INDEX["yscale"]] = 3.5
    R.block(S, I, "sup", 4)[:] = [1.0, 0.2, 0.0, 2.0]
    Y, U = delayed_data(2, T=80)
    state = replay(big, Y, U, np.zeros(1), None, "rls", cfg.learning_rate, cfg.rls_p0)
    S2, I2 = grow_controller(S, I, big, cfg, state)
    n = big.n_features
    assert I2[R.I_N] == n and I2[R.I_NB] == 4 and I2[R.I_NBH] == 4
    assert I2[R.I_HZ_AT] == 50 and I2[R.I_NEXC] == I[R.I_NEXC]
    np.testing.assert_array_equal(R.block(S2, I2, "theta", n), state[0].theta.ravel())
    np.testing.assert_array_equal(R.block(S2, I2, "P", n * n), state[0].P.ravel())
    np.testing.assert_array_equal(R.block(S2, I2, "uh", 4), state[5].ravel())
    assert S2[R.FLOAT_INDEX["trace_cap"]] == cfg.rls_p0 * n      # RLSState.initial's
    assert S2[R.FLOAT_INDEX["yscale"]] == 3.5
    for name in ("lev", "sup", "umin", "umax", "uprev", "ylo", "yhi"):
        size = int(I[R.BLOCK_SLOT[name] + 1] - I[R.BLOCK_SLOT[name]])
        np.testing.assert_array_equal(R.block(S2, I2, name, size),
                                      R.block(S, I, name, size), err_msg=name)


def dead_time_config(steps=500, **controller):
    return parse_config({"steps": steps, "seed": 1, "plant": dict(DEAD_TIME),
                         "reference": {"type": "reachable-steps", "hold": 100},
                         "controller": controller})


def rmse(res, window):
    return float(np.sqrt(np.mean((res.reference[window] - res.output[window]) ** 2)))


def test_a_plant_with_dead_time_grows_its_lags_on_both_engines_alike():
    """The compiled whole loop runs in two calls around the hand-over, the Python
    controller grows in its step: the same sample, the same lags, the same run to
    rounding; and from 50 samples after the hand-over the grown model's plan tracks
    better than the configured model's (measured: RMSE 0.046 against 0.26)."""
    notes = []
    res = run(dead_time_config(), engine="auto", notify=notes.append)
    s = res.summary()
    at = s["handover_at"]
    assert s["structure"]["input_lags"] > 2          # beyond the two samples of delay
    assert not any("Python reference engine" in n for n in notes)
    assert res.parameters is None                    # two sizes: not recorded
    ref = run(dead_time_config(), engine="python")
    assert ref.summary()["handover_at"] == at
    assert ref.summary()["structure"] == s["structure"]
    np.testing.assert_allclose(res.inputs, ref.inputs, rtol=0, atol=1e-7)
    np.testing.assert_allclose(res.output, ref.output, rtol=0, atol=1e-7)
    kept = run(dead_time_config(supervisor_handover_lags=0), engine="auto")
    assert kept.summary()["handover_at"] == at and "structure" not in kept.summary()
    np.testing.assert_array_equal(res.inputs[:at], kept.inputs[:at])
    after = slice(at + 50, None)
    assert rmse(res, after) < 0.5 * rmse(kept, after)


def test_the_compiled_controller_against_a_python_plant_grows_in_its_step():
    """The compiled controller driven step by step (a user's plant) grows at the hand-over
    sample as the whole compiled loop does."""
    from umodel.config.run import build
    from umodel.engine import simulate
    cfg = dead_time_config()
    whole = run(cfg, engine="auto")
    b = build(cfg)

    class Wrapped:                         # the same plant, not a compiled plant class
        def __init__(self, plant):
            self._p = plant
        def __getattr__(self, name):
            return getattr(self._p, name)

    res = simulate(Wrapped(b.plant), b.controller, b.reference, b.noise, cfg.steps,
                   b.warmup, engine="auto")
    assert res.summary()["structure"] == whole.summary()["structure"]
    np.testing.assert_allclose(res.inputs, whole.inputs, rtol=0, atol=1e-7)


def test_a_reset_controller_runs_its_configured_model_again():
    from umodel.config.run import build
    from umodel.simulation import simulate
    cfg = dead_time_config(steps=270)             # it hands over at sample 142
    b = build(cfg)
    ctrl = b.controller
    first = simulate(b.plant, ctrl, b.reference, b.noise, cfg.steps, b.warmup)
    assert ctrl.model.a0.nb > 1
    ctrl.reset()
    assert ctrl.model.a0.nb == 1
    again = simulate(b.plant, ctrl, b.reference, b.noise, cfg.steps, b.warmup)
    np.testing.assert_array_equal(first.inputs, again.inputs)


def test_the_summary_says_the_model_grew():
    import contextlib
    import io
    from umodel.cli.simulate import print_summary
    cfg = dead_time_config()
    s = run(cfg, engine="auto").summary()
    buf = io.StringIO()
    with contextlib.redirect_stdout(buf):
        print_summary(s, cfg)
    assert (f"at step {s['handover_at']}, its model grown to "
            f"{s['structure']['input_lags']} input lags from the run's data") in buf.getvalue()


@pytest.mark.parametrize("na, nb, degree, p, m", [(2, 1, 3, 1, 1), (2, 6, 3, 2, 2),
                                                  (0, 3, 2, 1, 2), (3, 0, 1, 2, 1)])
def test_the_arx_regressor_matrix_is_the_row_by_row_one(na, nb, degree, p, m):
    """The regressors of a plain ARX model built all at once equal, bit for bit, the
    rows of Eq. 14-15 built one by one from the controller's histories."""
    from umodel.control.structure import histories
    rng = np.random.default_rng(4)
    Y, U = rng.standard_normal((31, p)), rng.uniform(-1, 1, (30, m))
    u_rest = rng.uniform(-1, 1, m)
    model = UModel(p, m, degree, A0Spec("arx", na, nb))
    rows = [model.regressor(model.features0(*histories(model, Y, U, u_rest, s)), U[s])
            for s in range(30)]
    np.testing.assert_array_equal(regressor_matrix(model, Y, U, u_rest, None),
                                  np.array(rows))


def test_a_reading_lost_right_before_the_hand_over_leaves_the_model_as_it_is():
    """A non-finite reading at sample 132, where the run would hand over, moves the
    hand-over to 133: the data after the gap are one sample, too few to choose from, so
    both engines keep the model (which the run without the gap grows)."""
    from umodel.config.run import build
    from umodel.engine import simulate
    cfg = dead_time_config(steps=300)
    runs = {}
    for engine in ("auto", "python"):
        b = build(cfg)
        noise = np.array(b.noise, float)
        noise[132] = np.nan
        runs[engine] = simulate(b.plant, b.controller, b.reference, noise, cfg.steps,
                                b.warmup, record_parameters=False, engine=engine)
    s = runs["auto"].summary()
    assert s["handover_at"] == runs["python"].summary()["handover_at"] == 133
    assert "structure" not in s and "structure" not in runs["python"].summary()
    np.testing.assert_allclose(runs["auto"].inputs, runs["python"].inputs, rtol=0,
                               atol=1e-7)
    Y, U = np.zeros((1, 1)), np.zeros((0, 1))
    assert grow_input_lags(arx(1), Y, U, np.zeros(1), None, 8, HANDOVER_GUARD).model \
        == arx(1)


def test_a_re_excitation_on_the_hand_over_sample_re_opens_the_grown_model():
    """S3 and S4 on the same sample (seed 13, supervisor_after = 100: sample 131): both
    engines re-open the covariance of the grown model, so they agree."""
    cfg = parse_config({"steps": 400, "seed": 13, "plant": dict(DEAD_TIME),
                        "reference": {"type": "reachable-steps", "hold": 300},
                        "controller": {"supervisor_after": 100}})
    fast, ref = run(cfg, engine="auto"), run(cfg, engine="python")
    s = fast.summary()
    assert s["handover_at"] == ref.summary()["handover_at"] == 131
    assert s["reexcitations"] == 1 and s["structure"] == ref.summary()["structure"]
    np.testing.assert_allclose(fast.inputs, ref.inputs, rtol=0, atol=1e-7)


def test_a_grown_compiled_controller_s_twin_and_batch_runs():
    """reference_twin is the configured model's; simulate_batch runs a controller that
    grows as simulate_fast does."""
    from umodel.config.run import build
    from umodel.engine import _handover_model
    from umodel.fast import FastIMC, simulate_batch, simulate_fast
    cfg = dead_time_config()
    b = build(cfg)
    ctrl = FastIMC.from_reference(b.controller)
    first = simulate_fast(b.plant, ctrl, b.reference, b.noise, cfg.steps, b.warmup)
    at = run(cfg, engine="auto").summary()["handover_at"]
    grow = _handover_model(first, ctrl, at)
    one = simulate_fast(b.plant, ctrl.with_handover(at, grow), b.reference, b.noise,
                        cfg.steps, b.warmup)
    batch = simulate_batch([b.plant], [ctrl.with_handover(at, grow)], [b.reference],
                           [b.noise], cfg.steps, b.warmup)[0]
    np.testing.assert_array_equal(one.inputs, batch.inputs)
    assert batch.info["structure"] == one.info["structure"]
    twin = ctrl.with_handover(at, grow)
    simulate_fast(b.plant, twin, b.reference, b.noise, cfg.steps, b.warmup)
    assert twin.model.a0.nb > 1 and twin.reference_twin().model == b.controller.model


@pytest.mark.parametrize("which", ["dead-time", "non-minimum-phase", "no start-up"])
def test_the_compiled_controller_hands_over_live_as_the_python_one(which):
    """FastIMC(live_handover=True), the real-time loop's compiled controller, watches for
    the hand-over around its compiled step: driven sample by sample it hands over at the
    Python controller's sample, with the same lags, and the same inputs to rounding."""
    from test_handover import nmp_config
    from umodel.config.run import build
    from umodel.fast import FastIMC
    from umodel.simulation import simulate
    cfg = {"dead-time": dead_time_config, "non-minimum-phase": nmp_config,
           "no start-up": lambda: nmp_config(excitation_steps=0)}[which]()
    b = build(cfg)
    ctrl = FastIMC.from_reference(b.controller, live_handover=True)
    # the preview the hand-over's horizon needs, from the first sample (as UModelIMC)
    assert ctrl.preview_length == b.controller.preview_length \
        == b.controller.config.supervisor.handover
    res = simulate(b.plant, ctrl, b.reference, b.noise, cfg.steps, b.warmup)
    ref = run(cfg, engine="python")
    assert res.summary()["handover_at"] == ref.summary()["handover_at"]
    assert res.summary().get("structure") == ref.summary().get("structure")
    np.testing.assert_allclose(res.inputs, ref.inputs, rtol=0, atol=1e-7)
    ctrl.reset()                     # back to the watch, the configured model
    assert ctrl.model == b.controller.model and "handover_at" not in ctrl.run_info()


def test_the_real_time_loop_takes_the_live_hand_over():
    from umodel.cli.realtime import _controller_for
    from umodel.config.run import build
    assert _controller_for(build(dead_time_config()), "fast").live_handover
    lms = dead_time_config(estimator="nlms", learning_rate=0.5)
    assert not _controller_for(build(lms), "fast").live_handover     # no hand-over (RLS only)


def test_a_live_controller_runs_sample_by_sample_only():
    """The whole compiled loop cannot run the live watch: simulate_fast refuses such a
    controller, umodel.engine.simulate runs it sample by sample (and hands over)."""
    from umodel.config.run import build
    from umodel.engine import simulate
    from umodel.errors import ParameterError
    from umodel.fast import FastIMC, simulate_fast
    cfg = dead_time_config()
    b = build(cfg)
    with pytest.raises(ParameterError, match="sample by sample"):
        simulate_fast(b.plant, FastIMC.from_reference(b.controller, live_handover=True),
                      b.reference, b.noise, cfg.steps, b.warmup)
    b = build(cfg)                     # (the first twin drew from the controller's rng)
    res = simulate(b.plant, FastIMC.from_reference(b.controller, live_handover=True),
                   b.reference, b.noise, cfg.steps, b.warmup)
    assert res.summary()["handover_at"] == run(cfg, engine="auto").summary()["handover_at"]


@pytest.mark.parametrize("spike", [1e17, 3e10])
def test_the_watch_s_exact_sums_after_a_huge_error(spike):
    """A huge error in the window, then errors just above the tolerance with every input
    out of reach: the watch (exact sums, math.fsum) fires where handover_at does."""
    from umodel.control.supervisor import HandoverWatch, SupervisorOptions, handover_at
    W, n = 10, 64
    eps = [0.0] * 12 + [spike] + [0.1000001] * (n - 13)
    unreachable = [False] * 22 + [True] * (n - 22)
    U = np.array([0.0 if i % 2 == 0 else 0.3 for i in range(n + 2)])[:, None]
    w = HandoverWatch(W, 0.1, [-1.0], [1.0], 0.0)
    fired = next(i for i, (e, on) in enumerate(zip(eps, unreachable))
                 if w.observe(np.array([0.0]), np.array([e]), np.array([1.0]),
                              U[i + 1], U[i], on))
    R = np.zeros((n + 3, 1))
    R[2:n + 2, 0] = eps
    unr = np.zeros(n + 2, bool)
    unr[1:n + 1] = unreachable
    at = handover_at(SupervisorOptions(handover_window=W, handover_chatter=0.0),
                     np.zeros((n + 2, 1)), U, R, np.zeros(n + 2, bool),
                     np.zeros(n + 2, bool), 1, [-1.0], [1.0], unreachable=unr)
    assert at - 2 == fired


def test_the_samples_kept_as_a_controller_runs_are_those_of_a_record():
    """HandoverData (kept by both controllers) and handover_data (on a recorded run) give
    the same window, across a rejected reading and past HANDOVER_DATA samples."""
    from umodel.control.supervisor import HandoverData
    T = HANDOVER_DATA + 300
    rng = np.random.default_rng(5)
    Y, U = rng.standard_normal((T, 2)), rng.standard_normal((T, 1))
    rej = np.zeros(T, bool)
    rej[[40, 41, 700]] = True
    kept = HandoverData(np.array([0.3]))
    for t in range(T):
        if rej[t]:
            kept.restart(U[t - 1])           # the held input is the input of that sample
            U[t] = U[t - 1]
            continue
        kept.add_output(Y[t])
        if t in (39, 42, 900, T - 1):        # a hand-over at t: before U(t) is chosen
            for a, b in zip(kept.window(2, 1), handover_data(Y, U, rej, t, np.array([0.3]))):
                np.testing.assert_array_equal(a, b)
        kept.add_input(U[t])
