"""Direct inverse of a SISO U-model through the roots of its polynomial.

``c + sum_j a_j u^j = E`` is a polynomial of degree ``M`` in ``u`` (Eq. 2-3): its real
roots inside the limits are the exact inverses. The root nearest the previous input is
chosen (continuity of the control signal); when no real root lies inside the limits, the
point of the limits' interval with the smallest ``|F(u) - E|`` is returned (a limit or a
turning point of the polynomial). It is an independent check of the Newton solver.
"""

from __future__ import annotations

import numpy as np

__all__ = ["roots_inverse"]


def roots_inverse(c: float, a: np.ndarray, target: float, u_prev: float,
                  u_min: float, u_max: float) -> tuple[float, bool]:
    """Inverse of ``c + a[0] u + a[1] u^2 + ... = target`` inside ``[u_min, u_max]``.

    Returns
    -------
    u : float
    exact : bool
        True if ``u`` is a root, False if it is only the closest point.
    """
    a = np.asarray(a, float).reshape(-1)
    coeffs = np.concatenate([a[::-1], [c - target]])  # highest power first, numpy.roots
    nz = np.flatnonzero(np.abs(coeffs) > 0)
    if nz.size == 0 or nz[0] == len(coeffs) - 1:
        real = np.zeros(0)
    else:
        r = np.roots(coeffs[nz[0]:])
        tol = 1e-9 * max(1.0, float(np.max(np.abs(r)))) if r.size else 0.0
        real = r[np.abs(r.imag) <= tol].real
    inside = real[(real >= u_min) & (real <= u_max)]
    if inside.size:
        return float(inside[np.argmin(np.abs(inside - u_prev))]), True

    def F(u):
        return c + np.polyval(np.concatenate([a[::-1], [0.0]]), u) - target

    cand = [u_min, u_max]
    if a.size > 1:
        d = np.roots((np.arange(1, a.size + 1) * a)[::-1]) if np.any(a[1:]) else np.zeros(0)
        cand += [float(z.real) for z in np.atleast_1d(d)
                 if abs(z.imag) < 1e-9 and u_min <= z.real <= u_max]
    cand = np.array(cand)
    return float(cand[np.argmin(np.abs(F(cand)))]), False
