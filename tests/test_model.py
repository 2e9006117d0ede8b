"""The U-model structure (paper Section 2): Eq. 5, 6, 14-16 and the Jacobian of Eq. 10/37.

Reference values are hand-written sums of the paper's formulas and central finite
differences, independent of the vectorised code under test.
"""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from umodel.errors import DimensionError
from umodel.model import A0Spec, UModel


def _hand_F(c, A, u):
    """Eq. 5 written out: ``y_i = c_i + sum_j sum_k A_j[i, k] u_k^j``."""
    M, p, m = A.shape
    y = [float(c[i]) for i in range(p)]
    for i in range(p):
        for j in range(1, M + 1):
            for k in range(m):
                y[i] += A[j - 1][i, k] * u[k] ** j
    return np.array(y)


def test_input_powers_layout_eq6():
    """Eq. 6: ``U^j = [u_1^j ... u_m^j]``, stacked ``[U; U^2; ...; U^M]`` (Eq. 15)."""
    model = UModel(2, 3, degree=3, a0=A0Spec(kind="constant"))
    u = np.array([2.0, -1.0, 0.5])
    expected = [2.0, -1.0, 0.5, 4.0, 1.0, 0.25, 8.0, -1.0, 0.125]
    np.testing.assert_array_equal(model.input_powers(u), expected)


def test_regressor_powers_are_the_inverse_s_powers():
    """The regressor's ``U^j`` (Eq. 6, 15) and the polynomial form's (Eq. 5, the inverse's
    ``F(U)``) are the same numbers: repeated products ``U^(j-1) * U``, not ``pow``, which
    differs from the products in the last bit for some ``u`` (picked here so that it does:
    the test would not tell the two apart otherwise)."""
    rng = np.random.default_rng(3)
    x = rng.uniform(-3, 3, 20000)
    odd = x[(x ** 3.0) != (x * x) * x][:3]         # ** with a float exponent: libm pow
    assert odd.size == 3
    model = UModel(1, 3, degree=4, a0=A0Spec(kind="arx", output_lags=1, input_lags=1))
    cubes = (odd * odd) * odd
    np.testing.assert_array_equal(model.input_powers(odd)[6:9], cubes)
    phi0 = model.features0(np.zeros((1, 1)), odd[None, :])
    np.testing.assert_array_equal(phi0[1 + 1 + 6:1 + 1 + 9], cubes)   # [1, y, U, U^2, U^3, ..]
    for k in range(3):                              # F(U) with A_3 = e_k: the cube alone
        A = np.zeros((4, 1, 3))
        A[2, 0, k] = 1.0
        assert UModel.evaluate(np.zeros(1), A, odd)[0] == cubes[k]


def test_evaluate_matches_hand_formula_eq5():
    rng = np.random.default_rng(0)
    for p, m, M in [(1, 1, 3), (2, 2, 3), (3, 2, 4), (2, 3, 1)]:
        c = rng.normal(size=p)
        A = rng.normal(size=(M, p, m))
        u = rng.uniform(-2, 2, size=m)
        np.testing.assert_allclose(UModel.evaluate(c, A, u), _hand_F(c, A, u), rtol=1e-13,
                                   atol=1e-13)


def test_evaluate_siso_is_polynomial_eq2():
    """SISO Eq. 2: ``y = alpha_0 + alpha_1 u + ... + alpha_M u^M`` equals numpy.polyval."""
    a = np.array([-31.549, 41.732, 24.201, 68.634])
    for u in (0.0, 0.26, 0.7, 1.0):
        expected = np.polyval(np.concatenate([a[::-1], [1.5]]), u)
        got = UModel.evaluate(np.array([1.5]), a.reshape(4, 1, 1), np.array([u]))
        assert got[0] == pytest.approx(expected, rel=1e-13, abs=1e-12)


def test_regressor_output_equals_split_evaluate_eq15_16():
    """``Theta phi(t-1)`` (Eq. 16) equals ``c + sum_j A_j U^j`` (Eq. 5) from ``split``."""
    rng = np.random.default_rng(1)
    for a0 in (A0Spec("constant"), A0Spec("arx", 2, 1), A0Spec("arx", 1, 2),
               A0Spec("rbf", rbf_neurons=3), A0Spec("arx+rbf", 1, 1, rbf_neurons=2)):
        model = UModel(2, 2, degree=3, a0=a0)
        theta = rng.normal(size=(model.p, model.n_features))
        y_hist = rng.normal(size=(3, 2))
        u_hist = rng.uniform(-1, 1, size=(3, 2))
        phi0 = model.features0(y_hist, u_hist)
        assert phi0.shape == (model.n_features0,)
        u = rng.uniform(-1, 1, size=2)
        phi = model.regressor(phi0, u)
        assert phi.shape == (model.n_features,)
        np.testing.assert_array_equal(phi[:model.n_features0], phi0)
        c, A = model.split(theta, phi0)
        assert c.shape == (2,) and A.shape == (3, 2, 2)
        np.testing.assert_allclose(model.output(theta, phi), _hand_F(c, A, u), rtol=1e-12,
                                   atol=1e-12)


def test_split_layout_matches_theta_from_blocks():
    """``theta_from_blocks`` and ``split`` agree on the layout, against Eq. 14 written out.

    ``A_0 = c0 + a1 y(t-1) + a2 y(t-2) + sum_j B_j U^j(t-2)``, ``A_j = C_j``.
    """
    rng = np.random.default_rng(2)
    p, m, M = 2, 3, 2
    model = UModel(p, m, degree=M, a0=A0Spec("arx", output_lags=2, input_lags=1))
    assert model.n_features == 1 + p * 2 + m * M * 1 + m * M
    c0 = rng.normal(size=p)
    a = [rng.normal(size=(p, p)) for _ in range(2)]
    B = rng.normal(size=(M, p, m))
    C = [rng.normal(size=(p, m)) for _ in range(M)]
    theta = model.theta_from_blocks(c0=c0, a=a, b_powers=[B], coefficients=C)
    y_hist = rng.normal(size=(2, p))        # y(t-1), y(t-2)
    u_hist = rng.uniform(-1, 1, size=(1, m))  # U(t-2)
    c, A = model.split(theta, model.features0(y_hist, u_hist))
    c_hand = c0 + a[0] @ y_hist[0] + a[1] @ y_hist[1]
    for j in range(M):
        c_hand = c_hand + B[j] @ u_hist[0] ** (j + 1)
    np.testing.assert_allclose(c, c_hand, rtol=1e-12, atol=1e-12)
    np.testing.assert_array_equal(A, np.array(C))


def test_rbf_features_hand_formula():
    """``g_k = exp(-||z - c_k||^2 / (2 w^2))`` (Section 6.1 RBF network)."""
    model = UModel(2, 1, degree=1, a0=A0Spec("rbf", rbf_neurons=2, rbf_width=0.5))
    np.testing.assert_allclose(model.rbf_centres, [[-0.5, -0.5], [0.5, 0.5]])
    y = np.array([0.1, -0.3])
    g = model.rbf_features(y)
    for k, ck in enumerate(([-0.5, -0.5], [0.5, 0.5])):
        d2 = (y[0] - ck[0]) ** 2 + (y[1] - ck[1]) ** 2
        assert g[k] == pytest.approx(np.exp(-d2 / (2 * 0.25)), rel=1e-14)


@settings(max_examples=60, deadline=None)
@given(seed=st.integers(0, 2 ** 32 - 1), p=st.integers(1, 3), m=st.integers(1, 3),
       M=st.integers(1, 4))
def test_jacobian_matches_central_differences_eq10_37(seed, p, m, M):
    """``F'(U) = sum_j j A_j diag(U^{j-1})`` (Eq. 10; SISO Eq. 37) vs central differences."""
    rng = np.random.default_rng(seed)
    c = rng.normal(size=p)
    A = rng.normal(size=(M, p, m))
    u = rng.uniform(-1.5, 1.5, size=m)
    J = UModel.jacobian(A, u)
    assert J.shape == (p, m)
    h = 1e-6
    J_fd = np.empty((p, m))
    for k in range(m):
        e = np.zeros(m)
        e[k] = h
        J_fd[:, k] = (UModel.evaluate(c, A, u + e) - UModel.evaluate(c, A, u - e)) / (2 * h)
    np.testing.assert_allclose(J, J_fd, rtol=1e-6, atol=1e-6)


def test_jacobian_siso_eq37():
    """Eq. 37: ``y' = sum_j j alpha_j u^{j-1}``, by hand for the heat-exchanger polynomial."""
    a = np.array([-31.549, 41.732, 24.201, 68.634])
    u = 0.4
    hand = -31.549 + 2 * 41.732 * u + 3 * 24.201 * u ** 2 + 4 * 68.634 * u ** 3
    assert UModel.jacobian(a.reshape(4, 1, 1), np.array([u]))[0, 0] == pytest.approx(hand)


def test_split_rejects_wrong_theta_shape():
    model = UModel(2, 2, degree=2, a0=A0Spec("constant"))
    with pytest.raises(DimensionError, match="theta"):
        model.split(np.zeros((2, model.n_features + 1)), np.ones(1))


def test_theta_from_blocks_rejects_too_many_coefficients():
    model = UModel(1, 1, degree=2, a0=A0Spec("constant"))
    with pytest.raises(DimensionError):
        model.theta_from_blocks(coefficients=[np.ones((1, 1))] * 3)


def test_invalid_structures_are_refused():
    with pytest.raises(ValueError):
        UModel(0, 1)
    with pytest.raises(ValueError):
        UModel(1, 1, degree=0)
    with pytest.raises(ValueError):
        A0Spec(kind="polynomial")
