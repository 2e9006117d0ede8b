"""umodel.numeric: the ordered products shared by the reference and the kernels."""

import numpy as np
import pytest

from umodel.numeric import dot, solve


def test_dot_sums_left_to_right():
    """The order is the kernels' ``acc += a[k] * b[k]`` from 0: checked against a plain
    Python loop (an independent spelling of that order), bit for bit."""
    rng = np.random.default_rng(0)
    for n in (1, 2, 3, 7, 8, 17, 40):
        a = rng.standard_normal((3, n)) * 10.0 ** rng.integers(-6, 6, (3, n))
        b = rng.standard_normal(n)
        loop = []
        for row in a:
            acc = 0.0
            for x, y in zip(row, b):
                acc += x * y
            loop.append(acc)
        assert np.array_equal(dot(a, b), loop)
        np.testing.assert_allclose(dot(a, b), a @ b, rtol=1e-9, atol=1e-9 * np.abs(a).sum())
    assert dot(np.zeros((2, 0)), np.zeros(0)).tolist() == [0.0, 0.0]
    assert isinstance(dot([1.0, 2.0], [3.0, 4.0]), float)


def test_solve_against_lapack_and_on_a_singular_matrix():
    """numpy.linalg.solve (LAPACK gesv) is the reference value, to rounding."""
    rng = np.random.default_rng(1)
    for n in (1, 2, 3, 4):
        A = rng.standard_normal((n, n)) + n * np.eye(n)
        b = rng.standard_normal(n)
        np.testing.assert_allclose(solve(A, b), np.linalg.solve(A, b), rtol=1e-12, atol=1e-12)
    A = np.array([[0.0, 1.0], [0.0, 2.0]])          # a zero column: exactly singular
    assert np.isnan(solve(A, [1.0, 2.0])).all()
    A0 = np.array([[2.0, 1.0], [1.0, 3.0]])
    solve(A0, [1.0, 1.0])
    assert A0.tolist() == [[2.0, 1.0], [1.0, 3.0]]   # the inputs are not overwritten


@pytest.mark.parametrize("n", [2, 3])
def test_solve_pivots_on_the_largest_entry(n):
    """A leading zero needs the pivot: the result solves the system."""
    A = np.eye(n)[::-1] * np.arange(1.0, n + 1)
    b = np.arange(1.0, n + 1)
    x = solve(A, b)
    np.testing.assert_allclose(A @ x, b, rtol=1e-15)
