"""The supervisor that keeps adaptation alive (umodel/control/supervisor.py, S1-S3)."""

import numpy as np

from umodel.control import IMCConfig, UModelIMC
from umodel.estimation import RLSState
from umodel.control.supervisor import Supervisor, SupervisorOptions
from umodel.model import A0Spec, UModel
from umodel.plants import HammersteinPlant
from umodel.simulation import simulate


def _plant():
    # y(t+1) = 0.5 y(t) + u(t): steady-state gain 2, limits [-1, 1]
    return HammersteinPlant.from_arrays([[0.0, 1.0]], [[[0.5]]], [[[1.0]]], [-1.0], [1.0])


def _controller(supervise: bool, gain: float):
    """RLS U-model IMC started from parameters with input gain ``gain`` (the true one
    is +1) and a covariance that has shrunk to 1e-6 I: a run whose estimator has
    converged to a wrong estimate."""
    model = UModel(1, 1, 1, A0Spec("arx", 1, 0))
    theta = model.theta_from_blocks(c0=[0.0], a=[[[0.5]]], coefficients=[[[gain]]])
    cfg = IMCConfig(degree=1, a0=model.a0, estimator="rls", learning_rate=0.999,
                    rls_p0=1e3, excitation_steps=0, excitation_hold=4,
                    supervisor=SupervisorOptions(supervise, after=30, tolerance=0.1,
                                                 steps=40))
    ctrl = UModelIMC(model, cfg, [-1.0], [1.0], np.random.default_rng(0),
                     u_rest=np.zeros(1), theta0=theta)
    ctrl._y_lo, ctrl._y_hi = np.array([-2.0]), np.array([2.0])   # output range seen
    est = ctrl._est
    ctrl._est = RLSState(est.theta, 1e-6 * np.eye(est.theta.shape[1]), est.trace_cap)
    return ctrl


def _reference(n=801):
    return np.where(np.arange(n) < 200, 1.0, -1.0)[:, None]


def test_wrong_sign_gain_locks_up_without_the_supervisor():
    """The reference: with the wrong-sign gain the inverse sends the input to the limit
    away from the target, a constant input teaches RLS nothing (its covariance small),
    and the run ends stuck there with the error persisting."""
    res = simulate(_plant(), _controller(False, -1.0), _reference(), warmup=0)
    assert np.all(res.inputs[-100:] == res.inputs[-1])           # constant ...
    assert res.inputs[-1, 0] in (-1.0, 1.0)                      # ... on a limit
    assert np.min(np.abs(res.reference[-100:] - res.output[-100:])) >= 0.5
    assert "reexcitations" not in res.summary()                  # supervisor off


def test_supervisor_reexcites_a_locked_run_and_it_recovers():
    res = simulate(_plant(), _controller(True, -1.0), _reference(), warmup=0)
    s = res.summary()
    assert s["reexcitations"] >= 1
    assert np.any(res.flags["reexciting"])
    assert "reexciting" in res.columns()                         # in the log
    # after the intervention the loop tracks both set points
    for a, b in [(150, 200), (750, 800)]:
        assert np.max(np.abs(res.reference[a:b] - res.output[a:b])) < 0.05
    # the estimated input gain has the right sign again
    assert res.parameters[-1][0, -1] > 0


def test_the_tracking_figure_tells_the_start_up_from_a_re_excitation():
    """umodel.analysis.figures.tracking_figure: one shaded span per run of excited
    samples, labelled as the start-up (from sample 0) or a re-excitation, so that a
    re-excitation does not stretch a start-up band over the closed loop. The locked run
    above has no start-up (its parameters are given) and re-excites; the same plant
    with a start-up excitation has a start-up band that ends where it ends."""
    import matplotlib.pyplot as plt
    from umodel.analysis.figures import tracking_figure

    def spans(res):
        exc = res.flags["exciting"].astype(int)
        d = np.diff(np.concatenate([[0], exc, [0]]))
        return list(zip(np.flatnonzero(d == 1), np.flatnonzero(d == -1)))

    def drawn(fig):
        ax = fig.axes[0]
        # a span is a Rectangle (matplotlib >= 3.9) or a Polygon: its x extent in data
        xs = sorted((float(v[:, 0].min()), float(v[:, 0].max())) for v in
                    (p.get_patch_transform().transform(p.get_path().vertices)
                     if hasattr(p, "get_width") else np.asarray(p.get_xy())
                     for p in ax.patches))
        return xs, [a.get_text().strip() for a in ax.texts]

    res = simulate(_plant(), _controller(True, -1.0), _reference(), warmup=0)
    runs = spans(res)
    assert runs and runs[0][0] > 0                   # re-excitations only
    fig = tracking_figure(res)
    xs, labels = drawn(fig)
    plt.close(fig)
    assert [x[0] for x in xs] == [res.time[i0] for i0, _ in runs]
    assert "start-up excitation" not in labels and labels.count("re-excitation") == 1

    model = UModel(1, 1, 1, A0Spec("arx", 1, 0))
    cfg = IMCConfig(degree=1, a0=model.a0, estimator="rls", excitation_steps=40)
    ctrl = UModelIMC(model, cfg, [-1.0], [1.0], np.random.default_rng(0),
                     u_rest=np.zeros(1))
    res = simulate(_plant(), ctrl, _reference(), warmup=0)
    runs = spans(res)
    assert runs[0] == (0, 40)
    fig = tracking_figure(res)
    xs, labels = drawn(fig)
    plt.close(fig)
    assert xs[0] == (res.time[0], res.time[40])
    assert labels.count("start-up excitation") == 1


def test_supervisor_leaves_a_tracking_loop_alone():
    res = simulate(_plant(), _controller(True, 1.0), _reference(), warmup=0)
    assert res.summary()["reexcitations"] == 0
    assert not np.any(res.flags["reexciting"])


def test_progress_ends_a_streak():
    """A slow approach with the input on a limit is not a lock-up (S2: progress)."""
    sup = Supervisor(SupervisorOptions(True, after=5, tolerance=0.1, steps=3),
                     [-1.0], [1.0])
    u = np.array([1.0])
    started = [sup.observe(np.array([y]), np.array([1.0]), np.array([1.0]), u, u)
               for y in (-1.0, -0.7, -0.4, -0.1, 0.2, 0.4, 0.55, 0.65, 0.72)]
    assert not any(started)
    sup = Supervisor(SupervisorOptions(True, after=5, tolerance=0.1, steps=3),
                     [-1.0], [1.0])
    stuck = [sup.observe(np.array([0.0]), np.array([1.0]), np.array([1.0]), u, u)
             for _ in range(5)]
    assert stuck == [False] * 4 + [True] and sup.reexcitations == 1 and sup.active


def test_an_input_banging_between_the_limits_is_not_a_lock_up():
    """S2: an input that moves, even from limit to limit (a one-step inverse of a
    non-minimum-phase plant), excites the estimator; the supervisor stays out, while the
    same error with the input pinned on one limit trips it after ``after`` samples."""
    from umodel.control.supervisor import supervisor_observe, supervisor_state
    lo, hi = np.array([-1.0]), np.array([1.0])
    args = (np.array([0.0]), np.array([1.0]), np.array([1.0]))
    st = supervisor_state()
    u = [np.array([(-1.0) ** k]) for k in range(200)]
    fired = [supervisor_observe(st, *args, u[k], u[k - 1], lo, hi, 20, 0.1, 5)
             for k in range(1, 200)]
    assert not any(fired) and st[3] == 0
    st = supervisor_state()
    fired = [supervisor_observe(st, *args, hi, hi, lo, hi, 20, 0.1, 5) for _ in range(20)]
    assert fired == [False] * 19 + [True] and st[3] == 1 and st[2] == 5
