"""Energy analysis (paper Sections 4-5, Eq. 19-20, 23, 28, 32, 35; ERRATA items 5-8) and
the tracking metrics (CONTRACT.md section 2).

Eq. 32 is an exact identity for every ``mu`` once ``e_p`` is the a-posteriori error of
the update actually made (ERRATA 7); Eq. 28 follows from ``num - den = mu e^2 (mu/eta -
1)`` (expand ``||A~ - mu e phi'||^2`` with ``v~ = e - e_a``), so the ratio is ``<= 1``
exactly when ``mu <= eta``.
"""

from __future__ import annotations

import json
from types import SimpleNamespace

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from umodel.analysis.energy import energy_analysis
from umodel.config import build, load_config
from umodel.estimation import LMSState, eta_of, lms_update
from umodel.simulation import simulate
from umodel.simulation.metrics import tracking_metrics


# ----------------------------------------------------------- Eq. 32 / 28
def _one_update(seed, p, n, mu_over_eta, noise):
    rng = np.random.default_rng(seed)
    true = rng.normal(size=(p, n))
    theta = rng.normal(size=(p, n)) * rng.uniform(0.01, 3.0)
    phi = rng.normal(size=n) * rng.uniform(0.1, 10.0)
    v = noise * rng.normal(size=p)
    eta = eta_of(phi)
    mu = np.asarray(mu_over_eta, float) * eta
    e = true @ phi + v - theta @ phi             # a-priori error, e = e_a + v (ERRATA 5)
    new = lms_update(LMSState(theta), phi, e, mu).theta
    return true, theta, new, phi, e, v, mu, eta


def _ratios(true, theta, new, phi, e, mu, eta):
    before, after = true - theta, true - new
    e_a, e_p = before @ phi, after @ phi           # Eq. 19, Eq. 20
    v = e - e_a                                    # Eq. 23
    nb, na = np.sum(before ** 2, axis=1), np.sum(after ** 2, axis=1)
    r28 = (na + mu * e_a ** 2) / (nb + mu * v ** 2)
    r32 = (na + eta * e_a ** 2) / (nb + eta * e_p ** 2)
    return r28, r32


def _as_result(true, theta, new, phi, e, mu, eta):
    """A two-sample run whose update at t = 1 is the given one, for energy_analysis."""
    p, n = theta.shape
    y_m = theta @ phi
    return SimpleNamespace(
        parameters=np.stack([theta, new]), regressors=np.stack([phi, np.zeros(n)]),
        mu=np.stack([np.full(p, np.nan), mu]), eta=np.array([np.nan, eta]),
        yprime=np.ones((2, p)), flags={"updated": np.array([False, True])},
        measured=np.stack([np.zeros(p), y_m + e]), model_output=np.stack([np.zeros(p), y_m]))


_mu_ratio = st.floats(1e-4, 1e4).filter(lambda x: x > 0)


@settings(max_examples=200, deadline=None)
@given(seed=st.integers(0, 2 ** 32 - 1), p=st.integers(1, 3), n=st.integers(1, 8),
       ratio=st.lists(_mu_ratio, min_size=3, max_size=3), noise=st.sampled_from([0.0, 0.1, 2.0]))
def test_eq32_lossless_identity_for_every_mu(seed, p, n, ratio, noise):
    """Eq. 32 equals 1 to rounding for any ``mu > 0``, including ``mu > 2 eta`` (ERRATA 7)."""
    true, theta, new, phi, e, v, mu, eta = _one_update(seed, p, n, ratio[:p], noise)
    _, r32 = _ratios(true, theta, new, phi, e, mu, eta)
    np.testing.assert_allclose(r32, 1.0, rtol=1e-9, atol=0)
    out = energy_analysis(_as_result(true, theta, new, phi, e, mu, eta), true)
    assert out["updates"] == 1
    assert out["lossless_max_abs_deviation"] < 1e-9


@settings(max_examples=200, deadline=None)
@given(seed=st.integers(0, 2 ** 32 - 1), p=st.integers(1, 3), n=st.integers(1, 8),
       ratio=st.floats(1e-4, 1e4), noise=st.sampled_from([0.0, 0.1, 2.0]))
def test_eq28_contraction_iff_mu_at_most_eta(seed, p, n, ratio, noise):
    """Eq. 28: ratio ``<= 1`` for ``0 < mu <= eta`` and ``>= 1`` for ``mu > eta``."""
    true, theta, new, phi, e, v, mu, eta = _one_update(seed, p, n, np.full(p, ratio), noise)
    r28, _ = _ratios(true, theta, new, phi, e, mu, eta)
    # the identity behind it: num - den = mu e^2 (mu/eta - 1)
    before, after = true - theta, true - new
    e_a = before @ phi
    num = np.sum(after ** 2, axis=1) + mu * e_a ** 2
    den = np.sum(before ** 2, axis=1) + mu * (e - e_a) ** 2
    np.testing.assert_allclose(num - den, mu * e ** 2 * (mu / eta - 1), rtol=1e-6,
                               atol=1e-9 * np.max(num))
    if ratio <= 1.0:
        assert np.all(r28 <= 1.0 + 1e-12)
    else:
        assert np.all(r28 >= 1.0 - 1e-12)
    out = energy_analysis(_as_result(true, theta, new, phi, e, mu, eta), true)
    assert out["contraction_violations"] == 0
    assert out["steps_mu_below_eta"] == (1 if ratio < 1.0 else 0)


def test_errata5_noise_is_counted_once():
    """ERRATA 5: ``v~ = e - e_a`` (Eq. 23) is exactly the noise ``v``, not ``2 v``."""
    true, theta, new, phi, e, v, mu, eta = _one_update(1, 2, 5, [0.5, 0.5], 0.3)
    np.testing.assert_allclose(e - (true - theta) @ phi, v, rtol=1e-12, atol=1e-12)


# --------------------------------------------------- on a U-model plant
def _run(data_dir, name, **controller):
    cfg = load_config(data_dir / name)
    if controller:
        data = dict(cfg.data)
        data["controller"] = controller
        from umodel.config import parse_config
        cfg = parse_config(data)
    b = build(cfg)
    res = simulate(b.plant, b.controller, b.reference, b.noise, cfg.steps, b.warmup)
    return b, res


@pytest.mark.parametrize("name", ["umodel_2x2.toml", "umodel_2x2_noisy.toml"])
def test_errata5_measured_error_minus_e_a_on_a_run(name, data_dir):
    """On a closed loop, ``v~(t) = e(t) - e_a(t)`` (Eq. 23) is the noise counted once
    (ERRATA 5), seen through the regressor: ``A_0`` holds the *measured* ``y(t-1)``
    (``regressor_outputs = "measured"``, the default for this plant), so with output
    noise ``v~(t) = v(t) - a1 v(t-1)``; noise-free it is 0.

    This also checks the timing of the recorded history: ``phi(t-1)`` and ``Theta(t-1)``
    are the ones that predicted ``y(t)``."""
    b, res = _run(data_dir, name)
    assert b.controller.config.regressor_outputs == "measured"
    t = np.arange(1, res.steps)
    e = res.measured[t] - res.model_output[t]
    e_a = np.einsum("kpn,kn->kp", b.true_theta[None] - res.parameters[t - 1],
                    res.regressors[t - 1])
    v = res.measured - res.output
    np.testing.assert_allclose(e - e_a, v[t] - v[t - 1] @ b.plant.a[0].T, atol=1e-9)
    if "noisy" not in name:
        np.testing.assert_allclose(e - e_a, 0.0, atol=1e-9)
    else:
        assert np.std(v) > 0.01


def test_errata4_update_uses_the_stacked_regressor(data_dir):
    """ERRATA 4: ``Theta(t) - Theta(t-1) = mu e phi(t-1)^T`` with the full regressor, and
    ``eta(t) = 1 / ||phi(t-1)||^2`` of that same vector (Eq. 17, 25)."""
    b, res = _run(data_dir, "umodel_2x2_noisy.toml")
    for t in (5, 50, 300, 599):
        phi = res.regressors[t - 1]
        e = res.measured[t] - res.model_output[t]
        assert res.eta[t] == pytest.approx(1.0 / np.dot(phi, phi), rel=1e-12)
        np.testing.assert_allclose(res.mu[t], 0.5 * res.eta[t], rtol=1e-12)   # nlms, 0.5
        np.testing.assert_allclose(res.parameters[t] - res.parameters[t - 1],
                                   (res.mu[t] * e)[:, None] * phi[None, :], atol=1e-12)


@pytest.mark.parametrize("name", ["umodel_2x2.toml", "umodel_2x2_noisy.toml"])
def test_analyze_on_umodel_plant(name, data_dir, run_cli):
    """``umodel analyze``: Eq. 32 holds to rounding, Eq. 28 never violated with
    ``mu = 0.5 eta`` (the default NLMS), and the parameter error shrinks."""
    status, out, err = run_cli("analyze", data_dir / name, "--json")
    assert status == 0, err
    a = json.loads(out)
    assert a["true_parameters_known"] is True
    assert a["updates"] == 599                       # every step but the first
    assert a["lossless_max_abs_deviation"] < 1e-9
    assert a["contraction_violations"] == 0
    assert a["steps_mu_below_eta"] == a["updates"]
    assert a["mu_over_eta_median"] == pytest.approx(0.5)
    assert a["small_gain_delta"] == pytest.approx(0.5)        # |1 - mu/eta|, Eq. 35
    assert a["energy_ratio_max_mu_below_eta"] <= 1.0 + 1e-9
    assert a["parameter_error_final"] < 0.5 * a["parameter_error_initial"]
    assert a["diverged"] is False


@pytest.mark.parametrize("name", ["umodel_2x2.toml", "umodel_2x2_noisy.toml"])
def test_analyze_nlms_above_eta(name, data_dir, tmp_path, run_cli):
    """NLMS at 1.5 eta: every step has ``mu > eta`` (Eq. 28 ratio >= 1), still below
    ``2 eta`` (stable, ERRATA 8), and Eq. 32 still holds exactly."""
    text = (data_dir / name).read_text() + ('\n[controller]\nestimator = "nlms"\n'
                                            'learning_rate = 1.5\n')
    cfg = tmp_path / "run.toml"
    cfg.write_text(text)
    status, out, err = run_cli("analyze", cfg, "--json")
    assert status == 0, err
    a = json.loads(out)
    assert a["learning_rate"] == 1.5 and a["estimator"] == "nlms"
    assert a["updates"] > 0
    assert a["steps_mu_below_eta"] < a["updates"]
    assert a["steps_mu_below_eta"] == 0
    assert a["bounds_held"]["eq28_mu_below_eta"] == 0.0
    assert a["bounds_held"]["eq36_mu_below_2eta"] == 1.0
    assert a["mu_over_eta_median"] == pytest.approx(1.5)
    assert a["small_gain_delta"] == pytest.approx(0.5)
    assert a["lossless_max_abs_deviation"] < 1e-9
    assert a["contraction_violations"] == 0
    assert a["energy_ratio_max"] >= 1.0
    assert a["energy_ratio_max_mu_below_eta"] is None
    assert a["diverged"] is False


def test_energy_analysis_per_step_ratios_on_a_run(data_dir):
    """Per step, with ``mu = 1.5 eta``: every Eq. 28 ratio ``>= 1``, every Eq. 32 ratio 1;
    noise-free, the parameter error still shrinks (``mu < 2 eta``, ERRATA 8)."""
    b, res = _run(data_dir, "umodel_2x2.toml", estimator="nlms", learning_rate=1.5)
    out = energy_analysis(res, b.true_theta)
    per = out["per_step"]
    ok = np.isfinite(per["eq28"])
    assert ok.mean() > 0.99
    assert np.all(per["eq28"][ok] >= 1.0 - 1e-12)
    np.testing.assert_allclose(per["eq32"][np.isfinite(per["eq32"])], 1.0, rtol=1e-9)
    assert out["parameter_error_final"] < out["parameter_error_initial"]


def test_energy_analysis_without_true_parameters(data_dir):
    b, res = _run(data_dir, "umodel_2x2.toml")
    out = energy_analysis(res, None)
    assert out["true_parameters_known"] is False
    assert out["lossless_max_abs_deviation"] is None
    assert out["contraction_violations"] is None
    assert out["updates"] == 599
    assert "true parameters are unknown" in out["note"]      # says why they are null
    assert "note" not in energy_analysis(res, b.true_theta)


def test_energy_analysis_of_rls_checks_nothing(data_dir):
    """RLS has no learning rate mu: Eq. 28-38 check nothing, so every such figure is
    null (not a count of 0 violations) and the note says why."""
    b, res = _run(data_dir, "umodel_2x2.toml", estimator="rls", learning_rate=0.999)
    out = energy_analysis(res, b.true_theta)
    assert out["updates"] == 0 and "note" in out
    for key in ("contraction_violations", "lossless_max_abs_deviation", "energy_ratio_max",
                "small_gain_delta"):
        assert out[key] is None, key


# ------------------------------------------------------------- metrics
def test_tracking_metrics_hand_example():
    """CONTRACT.md section 2, over ``t >= warmup`` of ``r - y°``, by hand."""
    r = np.array([[9.0, 1.0], [1.0, 1.0], [2.0, 1.0], [3.0, 1.0], [4.0, 1.0]])
    y = np.array([[0.0, 0.0], [1.0, 1.5], [1.0, 1.0], [5.0, 0.0], [4.0, 2.0]])
    u = np.array([[0.0], [0.0], [1.0], [0.5], [-1.0]])
    m = tracking_metrics(r, y, u, np.array([-1.0]), np.array([1.0]), warmup=1, dt=0.5)
    err0 = np.array([0.0, 1.0, -2.0, 0.0])          # window t = 1..4
    err1 = np.array([-0.5, 0.0, 1.0, -1.0])
    for i, err in enumerate((err0, err1)):
        assert m["rmse"][i] == pytest.approx(np.sqrt(np.mean(err ** 2)))
        assert m["iae"][i] == pytest.approx(0.5 * np.sum(np.abs(err)))
        assert m["ise"][i] == pytest.approx(0.5 * np.sum(err ** 2))
        assert m["max_abs_error"][i] == pytest.approx(np.max(np.abs(err)))
    assert m["rmse"][0] == pytest.approx(np.sqrt(5 / 4))
    # std of r over the window: output 0 is 1..4 (std sqrt(1.25)); output 1 is constant
    assert m["relative_rmse"][0] == pytest.approx(np.sqrt(5 / 4) / np.sqrt(1.25))
    assert m["relative_rmse"][1] is None
    # inputs on a limit at t = 2 (u = 1) and t = 4 (u = -1): 2 of 4 samples
    assert m["u_saturated_fraction"] == pytest.approx(0.5)


def test_tracking_metrics_empty_window():
    m = tracking_metrics(np.ones((3, 2)), np.ones((3, 2)), np.zeros((3, 1)), np.array([-1.0]),
                         np.array([1.0]), warmup=5)
    assert m["rmse"] == [None, None] and m["u_saturated_fraction"] is None


def test_the_tracking_figure_gives_inputs_of_different_ranges_an_axis_each(tmp_path):
    """Inputs whose ranges lie far apart (a feed flow of 80-110 beside a coolant
    temperature of 285-300) get an axis each; inputs of one range share one."""
    import matplotlib.pyplot as plt
    from umodel.analysis.figures import tracking_figure
    t = np.arange(50.0)

    def result(inputs):
        n = len(t)
        return SimpleNamespace(output=np.zeros((n, 2)), reference=np.zeros((n, 2)),
                               inputs=inputs, time=t, dt=1.0, output_names=("a", "b"),
                               input_names=("q", "Tc"), flags={}, diverged=False,
                               diverged_at=None)

    apart = np.column_stack([95 + 15 * np.sin(t), 292 + 7 * np.cos(t)])
    fig = tracking_figure(result(apart), tmp_path / "apart.png")
    assert len(fig.axes) == 4 and [ln.get_label() for ln in fig.axes[2].lines] == ["q"]
    plt.close(fig)
    together = np.column_stack([0.5 + 0.3 * np.sin(t), 0.4 + 0.2 * np.cos(t)])
    fig = tracking_figure(result(together))
    assert len(fig.axes) == 3 and len(fig.axes[2].lines) == 2
    plt.close(fig)
