"""Inverting the U-model (paper Eq. 7-12 and the Remarks on singular Jacobians).

The Newton solver is checked against an independent method, the roots of the SISO
polynomial from ``numpy.roots``, and against known solutions of MIMO systems.
"""

from __future__ import annotations

import warnings

import numpy as np
import pytest
from hypothesis import assume, given, settings, strategies as st

from umodel.errors import ParameterError
from umodel.inversion import REMEDIES, NewtonOptions, NewtonSolver, roots_inverse
from umodel.inversion.newton import GRID_CANDIDATES, PROBE_ITER, grid_search, grid_size
from umodel.model import UModel
from umodel.plants.hammerstein import HEAT_EXCHANGER_POLY

#: the heat-exchanger nonlinearity as a SISO U-model, ``a_1 .. a_4`` (Section 6.2)
HX = np.array(HEAT_EXCHANGER_POLY[1:])


def _siso(a):
    return np.asarray(a, float).reshape(-1, 1, 1)


def _real_roots_in(coeffs_low_first, target, lo, hi):
    """Real roots of ``c + a1 u + ... = target`` inside ``[lo, hi]`` (numpy.roots)."""
    c = np.array(coeffs_low_first, float)
    c[0] -= target
    r = np.roots(c[::-1])
    real = r[np.abs(r.imag) < 1e-7].real
    return real[(real >= lo - 1e-9) & (real <= hi + 1e-9)]


@settings(max_examples=80, deadline=None)
@given(root=st.floats(-0.9, 0.9), a1=st.floats(0.5, 5.0), a2=st.floats(-2.0, 2.0),
       a3=st.floats(0.5, 3.0), c=st.floats(-2.0, 2.0), u0=st.floats(-1.0, 1.0))
def test_newton_matches_numpy_roots_on_monotone_cubics(root, a1, a2, a3, c, u0):
    """A cubic with ``F' > 0`` has one real root: Newton and numpy.roots must agree."""
    assume(4 * a2 ** 2 - 12 * a1 * a3 < 0)          # F'(u) = a1 + 2 a2 u + 3 a3 u^2 > 0
    a = np.array([a1, a2, a3])
    target = c + a1 * root + a2 * root ** 2 + a3 * root ** 3
    roots = _real_roots_in([c, a1, a2, a3], target, -1.0, 1.0)
    assert roots.size == 1
    res = NewtonSolver(np.array([-1.0]), np.array([1.0])).solve(
        np.array([c]), _siso(a), np.array([target]), np.array([u0]))
    assert res.converged and not res.singular
    assert res.u[0] == pytest.approx(roots[0], abs=1e-7)
    u_r, exact = roots_inverse(c, a, target, u0, -1.0, 1.0)
    assert exact and u_r == pytest.approx(roots[0], abs=1e-9)


@settings(max_examples=60, deadline=None)
@given(r1=st.floats(-0.9, -0.1), r2=st.floats(0.1, 0.9), r3=st.floats(1.5, 3.0),
       k=st.floats(0.5, 3.0), which=st.sampled_from([0, 1]))
def test_newton_and_roots_on_cubics_with_several_roots(r1, r2, r3, k, which):
    """``F = k (u - r1)(u - r2)(u - r3)``, two roots in ``[-1, 1]``: warm started next to
    one, Newton finds it; roots_inverse picks the root nearest the previous input."""
    coeffs = k * np.poly([r1, r2, r3])[::-1]        # low power first: c, a1, a2, a3
    c, a = coeffs[0], coeffs[1:]
    roots = np.sort(_real_roots_in(coeffs, 0.0, -1.0, 1.0))
    np.testing.assert_allclose(roots, [r1, r2], atol=1e-8)
    start = roots[which] + 0.02
    res = NewtonSolver(np.array([-1.0]), np.array([1.0])).solve(
        np.array([c]), _siso(a), np.array([0.0]), np.array([start]))
    assert res.converged
    assert res.u[0] == pytest.approx(roots[which], abs=1e-7)
    u_r, exact = roots_inverse(c, a, 0.0, start, -1.0, 1.0)
    assert exact and u_r == pytest.approx(roots[which], abs=1e-9)


def _hx_minimum():
    """Minimum of the heat-exchanger nonlinearity on [0, 1], from numpy.roots of N'."""
    d = np.arange(1, 5) * HX                        # N'(u) coefficients, low power first
    r = np.roots(d[::-1])
    real = r[np.abs(r.imag) < 1e-9].real
    u_star = float(real[(real > 0) & (real < 1)][0])
    return u_star, float(np.polyval(np.concatenate([HX[::-1], [0.0]]), u_star))


@pytest.mark.parametrize("remedy", REMEDIES)
def test_singular_remedies_at_hx_minimum(remedy):
    """ERRATA 10: ``N'(u*) = 0`` at the minimum; started there, each remedy of the paper's
    Remarks returns a finite input inside the limits, reports the singular Jacobian, and
    still reaches a reachable target (``N(u) = 5`` has one root in [0, 1])."""
    u_star, _ = _hx_minimum()
    solver = NewtonSolver(np.array([0.0]), np.array([1.0]), NewtonOptions(remedy=remedy))
    with warnings.catch_warnings():
        warnings.simplefilter("error")               # no RuntimeWarning from a 0 division
        res = solver.solve(np.zeros(1), _siso(HX), np.array([5.0]), np.array([u_star]))
    assert res.singular
    assert np.all(np.isfinite(res.u)) and 0.0 <= res.u[0] <= 1.0
    root = _real_roots_in([0.0, *HX], 5.0, 0.0, 1.0)
    assert root.size == 1
    assert res.converged and res.u[0] == pytest.approx(root[0], abs=1e-7)


@pytest.mark.parametrize("remedy", REMEDIES)
def test_singular_remedies_without_restarts(remedy):
    """Without restarts, a start on the singular point still gives a finite in-limit input."""
    u_star, _ = _hx_minimum()
    solver = NewtonSolver(np.array([0.0]), np.array([1.0]),
                          NewtonOptions(remedy=remedy, restarts=False))
    res = solver.solve(np.zeros(1), _siso(HX), np.array([5.0]), np.array([u_star]))
    assert res.singular
    assert np.isfinite(res.u[0]) and 0.0 <= res.u[0] <= 1.0


def test_previous_remedy_reuses_last_good_inverse():
    """``"previous"``: after a well-conditioned solve, a singular Jacobian reuses its inverse."""
    u_star, _ = _hx_minimum()
    solver = NewtonSolver(np.array([0.0]), np.array([1.0]),
                          NewtonOptions(remedy="previous", restarts=False))
    solver.solve(np.zeros(1), _siso(HX), np.array([50.0]), np.array([0.8]))
    assert solver._last_inverse is not None
    res = solver.solve(np.zeros(1), _siso(HX), np.array([5.0]), np.array([u_star]))
    assert res.singular and res.u[0] != u_star and 0.0 <= res.u[0] <= 1.0


def test_unreachable_target_above_range_returns_limit():
    """``N(1) ~ 103`` is the largest value in [0, 1]: asking for 200 gives ``u = 1``."""
    solver = NewtonSolver(np.array([0.0]), np.array([1.0]))
    res = solver.solve(np.zeros(1), _siso(HX), np.array([200.0]), np.array([0.5]))
    assert not res.converged and res.at_limit
    assert res.u[0] == 1.0
    assert res.residual == pytest.approx(200.0 - np.sum(HX), rel=1e-12)
    u_r, exact = roots_inverse(0.0, HX, 200.0, 0.5, 0.0, 1.0)
    assert not exact and u_r == 1.0


def test_unreachable_target_below_minimum_returns_turning_point():
    """Below ``min N ~ -4.64`` (ERRATA 10) the closest point is the minimum ``u* ~ 0.26``."""
    u_star, x_star = _hx_minimum()
    assert u_star == pytest.approx(0.26, abs=0.01) and x_star == pytest.approx(-4.64, abs=0.01)
    solver = NewtonSolver(np.array([0.0]), np.array([1.0]))
    res = solver.solve(np.zeros(1), _siso(HX), np.array([-10.0]), np.array([0.6]))
    assert not res.converged and not res.at_limit
    # the damped steps stop within the last halving (~0.5/2^8 of the range) of u*, so the
    # residual is optimal to ~N''(u*) du^2 / 2 ~ 1e-4
    assert res.u[0] == pytest.approx(u_star, abs=3e-3)
    assert res.residual == pytest.approx(10.0 + x_star, abs=1e-3)
    assert res.residual >= 10.0 + x_star - 1e-12     # never better than the true minimum
    u_r, exact = roots_inverse(0.0, HX, -10.0, 0.6, 0.0, 1.0)
    assert not exact and u_r == pytest.approx(u_star, abs=1e-9)


def test_unreachable_mimo_target_ends_on_a_limit():
    """Linear 2x2 model ``y = I u`` with limits [0, 1]: target (2, 0.5) -> u = (1, 0.5)."""
    A = np.eye(2)[None]
    solver = NewtonSolver(np.zeros(2), np.ones(2))
    res = solver.solve(np.zeros(2), A, np.array([2.0, 0.5]), np.array([0.5, 0.5]))
    assert not res.converged and res.at_limit
    np.testing.assert_allclose(res.u, [1.0, 0.5], atol=1e-9)


@pytest.mark.parametrize("m", [2, 3])
@pytest.mark.parametrize("seed", range(5))
def test_mimo_newton_recovers_known_solution(m, seed):
    """``F(U*) = E`` for a well-conditioned MIMO cubic model: Newton returns ``U*``."""
    rng = np.random.default_rng(seed)
    M = 3
    A = np.zeros((M, m, m))
    A[0] = np.eye(m) * 2.0 + 0.3 * rng.normal(size=(m, m))
    A[1:] = 0.2 * rng.normal(size=(M - 1, m, m))
    c = rng.normal(size=m)
    u_true = rng.uniform(-0.8, 0.8, size=m)
    assume_cond = np.linalg.cond(UModel.jacobian(A, u_true))
    assert assume_cond < 1e3
    target = UModel.evaluate(c, A, u_true)
    solver = NewtonSolver(-np.ones(m), np.ones(m))
    res = solver.solve(c, A, target, u_true + rng.uniform(-0.1, 0.1, size=m))
    assert res.converged and not res.singular and not res.at_limit
    np.testing.assert_allclose(res.u, u_true, atol=1e-8)
    np.testing.assert_allclose(UModel.evaluate(c, A, res.u), target, atol=1e-8)


@pytest.mark.parametrize("m", [1, 2, 3, 4])
@pytest.mark.parametrize("seed", range(3))
def test_grid_search_is_the_brute_force_minimum(m, seed):
    """The separable tabulation picks the grid point that evaluating ``F`` (Eq. 5,
    ``UModel.evaluate``) at every point of the grid and taking the least residual picks."""
    rng = np.random.default_rng(seed)
    p, M = m, 3
    A = rng.normal(size=(M, p, m))
    c, target = rng.normal(size=p), 3.0 * rng.normal(size=p)
    lo, hi = -rng.uniform(0.5, 2, m), rng.uniform(0.5, 2, m)
    [(u, res)] = grid_search(c, A, target, lo, hi)
    G = grid_size(m)
    axes = [np.linspace(lo[i], hi[i], G) for i in range(m)]
    pts = np.array(np.meshgrid(*axes, indexing="ij")).reshape(m, -1).T
    brute = np.array([np.linalg.norm(UModel.evaluate(c, A, q) - target) for q in pts])
    assert res == pytest.approx(brute.min(), rel=1e-12)
    k = int(np.argmin(brute))
    np.testing.assert_allclose(u, pts[k], atol=1e-12)


# F_i(u) = u_i^3 - 3 u_i plus a weak coupling, on [-2, 2.5]^2: a local maximum F = 2 at
# u = -1, and one branch above it, right of u = 2
_CUBIC = np.zeros((3, 2, 2))
_CUBIC[0] = -3.0 * np.eye(2) + 0.01 * np.array([[0.0, 1.0], [1.0, 0.0]])
_CUBIC[2] = np.eye(2)
_LO, _HI = -2.0 * np.ones(2), 2.5 * np.ones(2)


@pytest.mark.parametrize("t1", [5.0, 2.5])
def test_global_search_finds_the_far_branch_mimo(t1):
    """Target (t1, 1) from a warm start left of the local maximum: Newton alone stalls at
    ``u_1 ~ -1``; the solution has ``u_1`` near the real root of ``u^3 - 3u - t1``
    (numpy.roots), on the other branch, which the grid search reaches. With t1 = 2.5 the
    branch is steep (F' ~ 10 at the root), and on the grid (step 0.28) it looks worse
    than the stall (residual 0.5): the best grid point alone would miss it, the further
    candidates in other basins do not."""
    c, target, u0 = np.zeros(2), np.array([t1, 1.0]), np.array([-1.5, -1.5])
    stalled = NewtonSolver(_LO, _HI, NewtonOptions(restarts=False)).solve(c, _CUBIC, target, u0)
    assert not stalled.converged and stalled.u[0] < 0
    [(g, _)] = grid_search(c, _CUBIC, target, _LO, _HI, u_away=stalled.u)
    assert (g[0] > 1.5) == (t1 == 5.0)          # what the best grid point alone sees
    res = NewtonSolver(_LO, _HI).solve(c, _CUBIC, target, u0)
    assert res.converged
    np.testing.assert_allclose(UModel.evaluate(c, _CUBIC, res.u), target, atol=1e-8)
    r = np.roots([1.0, 0.0, -3.0, -t1])
    root = float(r[np.abs(r.imag) < 1e-9].real[0])
    assert res.u[0] == pytest.approx(root, abs=0.05)


def _recorded_solve(target, u0=(-1.5, -1.5)):
    """NewtonSolver.solve on the cubic above, recording every Newton run it makes."""
    solver = NewtonSolver(_LO, _HI)
    calls, run = [], solver._newton

    def record(c, A, tg, start, max_iter=None):
        res = run(c, A, tg, start, max_iter)
        calls.append((max_iter, np.array(start, float), res))
        return res

    solver._newton = record
    return solver.solve(np.zeros(2), _CUBIC, np.asarray(target, float), np.array(u0)), calls


def test_restarts_probe_every_start_then_run_only_the_best_probe_on():
    """After a warm start that does not converge, every grid candidate gets PROBE_ITER
    iterations; the probe of least residual (here the third: the only one on the steep
    branch of target (2.5, 1), see above) runs on from where it stopped, for the rest of
    the iteration cap, and converges."""
    res, calls = _recorded_solve((2.5, 1.0))
    (cap0, _, warm), probes, (cap1, start1, last) = calls[0], calls[1:-1], calls[-1]
    assert cap0 is None and not warm.converged
    picks = grid_search(np.zeros(2), _CUBIC, np.array([2.5, 1.0]), _LO, _HI, u_away=warm.u,
                        count=GRID_CANDIDATES)
    assert len(probes) == len(picks) == GRID_CANDIDATES
    for (cap, start, r), (g, _) in zip(probes, picks):
        assert cap == PROBE_ITER and r.iterations == PROBE_ITER
        np.testing.assert_array_equal(start, g)
    lead = min(range(len(probes)), key=lambda k: probes[k][2].residual)
    assert lead == 2
    assert cap1 == NewtonOptions().max_iter - PROBE_ITER
    np.testing.assert_array_equal(start1, probes[lead][2].u)
    assert last.converged and res.converged
    np.testing.assert_allclose(UModel.evaluate(np.zeros(2), _CUBIC, res.u), [2.5, 1.0],
                               atol=1e-8)


def test_no_probe_runs_on_when_none_beats_the_warm_start():
    """Target (-9, 1) lies below the reachable set (min F_1 = -2 at u_1 = 1 or -2): the
    warm start's closest point is as good as it gets, every probe ends above it, and none
    is run on."""
    res, calls = _recorded_solve((-9.0, 1.0))
    warm = calls[0][2]
    assert [cap for cap, _, _ in calls[1:]] == [PROBE_ITER] * GRID_CANDIDATES
    assert all(r.residual > warm.residual for _, _, r in calls[1:])
    np.testing.assert_array_equal(res.u, warm.u)
    assert res.residual == warm.residual


def test_newton_stays_inside_limits_from_outside_start():
    solver = NewtonSolver(np.array([0.0, 0.0]), np.array([1.0, 1.0]))
    res = solver.solve(np.zeros(2), np.eye(2)[None], np.array([0.3, 0.7]), np.array([5.0, -5.0]))
    assert res.converged
    np.testing.assert_allclose(res.u, [0.3, 0.7], atol=1e-9)


def test_newton_options_are_checked():
    with pytest.raises(ParameterError) as exc:
        NewtonOptions(remedy="lu")
    assert exc.value.name == "NewtonOptions.remedy"
    with pytest.raises(ParameterError):
        NewtonOptions(max_iter=0)
    with pytest.raises(ParameterError):
        NewtonOptions(tol=0.0)
