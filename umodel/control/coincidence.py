"""The held-input inverse: the one-step inverse moved to a later coincidence point when the
model shows an inverse response.

The one-step inverse (Eq. 7) asks ``Y_m(t+1)(U) = E(t+1)``. When the model's one-step
response to a held input has the opposite sign to its steady-state response (a
non-minimum-phase zero: the output first moves the wrong way), that inverse is unstable:
it drives the input the wrong way into a limit. The held-input inverse
(``inverse = "coincidence"``) instead asks that the model's output, with the input held
at ``U`` from ``t`` on, meet the target ``N`` samples ahead (numbered C1-C3 here; the
paper has the one-step inverse only)::

    Y_m(t+N)(U) = E(t+1),   U(t) = ... = U(t+N-1) = U                         (C1)

For an ``A_0`` linear in past outputs (ARX, Eq. 14) and ``U`` held, ``Y_m(t+k+1)`` is a
polynomial in ``U`` of the U-model's own form, ``f_k + sum_j G_kj U^j``, by the recursion
of the prediction (past outputs beyond ``t`` are ``y^ = Y_m + d_f``, as in the IMC)::

    f_k  = c_0 + sum_l a_l (f_{k-l-1} + d_f  or  y^(t+k-l))
               + sum_{l: k-1-l < 0} sum_j B_lj U(t+k-1-l)^j
    G_kj = A_j + sum_{l <= k-1} a_l G_{k-l-1,j} + sum_{l <= k-1} B_lj                (C2)

(``f_0 = Theta_0 phi_0`` and ``G_0j = A_j``: ``N = 1`` is Eq. 7 exactly), so (C1) is
solved by the same Newton-Raphson inverse (Eq. 12), on ``(f_{N-1}, G_{N-1})``.

**Coincidence point (C3).** ``S_k = sum_j j G_kj diag(U^{j-1})`` is the model's step
response ``dY_m(t+k+1) / dU`` at the previous input and ``S_inf`` its steady-state gain
``(I - sum_l a_l)^{-1} (sum_l B'_l + F')``. When the model is stable and
``det S_0`` has the sign of ``det S_inf`` (no inverse response), ``N = 1``: the inverse
is Eq. 7. Otherwise ``N`` is the first ``k + 1`` at which ``det S_k`` has the sign of
``det S_inf`` and ``|det S_k|^(1/m) >= FRACTION |det S_inf|^(1/m)``, at most
``MAX_HORIZON``. Square models only (others keep ``N = 1``).

Everything here is a function of arrays, so that it can be compiled as the rest of the
inverse is.
"""

from __future__ import annotations

import numpy as np

__all__ = ["arx_blocks", "held_input_polynomial", "steady_state_gain", "coincidence_point",
           "held_inverse_polynomial", "FRACTION", "MAX_HORIZON"]

#: the step response must reach this fraction of the steady-state gain at the
#: coincidence point (C3)
FRACTION = 0.5
#: the farthest coincidence point, in samples (C3)
MAX_HORIZON = 200


def arx_blocks(theta: np.ndarray, p: int, m: int, M: int, na: int, nb: int):
    """``c_0`` (p,), ``a`` (na, p, p), ``B`` (nb, M, p, m) and ``A`` (M, p, m) of a U-model
    with an ARX ``A_0`` (Eq. 14-16), from ``theta`` (p, n) in :class:`UModel`'s layout
    (``phi_0 = [1, y lags, input powers of the lags]``, then ``U, ..., U^M``)."""
    c0 = theta[:, 0].copy()
    a = np.empty((na, p, p))
    for l in range(na):
        a[l] = theta[:, 1 + l * p:1 + (l + 1) * p]
    col = 1 + na * p
    B = np.empty((nb, M, p, m))
    for l in range(nb):
        for j in range(M):
            B[l, j] = theta[:, col + (l * M + j) * m:col + (l * M + j + 1) * m]
    col += nb * M * m
    A = np.empty((M, p, m))
    for j in range(M):
        A[j] = theta[:, col + j * m:col + (j + 1) * m]
    return c0, a, B, A


def _powers(u, M):
    out = np.empty((M,) + u.shape)
    out[0] = u
    for j in range(1, M):
        out[j] = out[j - 1] * u
    return out


def _slope(G, u):
    """``sum_j (j + 1) G_j diag(u^j)`` (p, m): the Jacobian of ``sum_j G_j U^(j+1)``."""
    S = np.zeros(G.shape[1:])
    uj = np.ones_like(u)
    for j in range(G.shape[0]):
        S += (j + 1) * G[j] * uj[None, :]
        uj = uj * u
    return S


def _held_step(k, f, G, c0, a, B, A, y_hist, u_hist, d_f):
    """``f[k]``, ``G[k]`` of (C2) from ``f[:k]``, ``G[:k]`` (in place)."""
    na, nb = a.shape[0], B.shape[0]
    M = A.shape[0]
    fk = c0.copy()
    Gk = A.copy()
    for l in range(na):
        if k - l >= 1:
            fk += a[l] @ (f[k - l - 1] + d_f)
            Gk += np.einsum("pq,jqm->jpm", a[l], G[k - l - 1])
        else:
            fk += a[l] @ y_hist[l - k]
    for l in range(nb):
        q = k - 1 - l
        if q >= 0:
            Gk += B[l]
        else:
            uj = _powers(u_hist[-q - 1], M)
            for j in range(M):
                fk += B[l, j] @ uj[j]
    f[k], G[k] = fk, Gk


def held_input_polynomial(c0, a, B, A, y_hist, u_hist, d_f, N):
    """``(f_k, G_k)`` of (C2) for ``k = 0 .. N-1``: ``Y_m(t+k+1) = f_k + sum_j G_kj U^j``
    with ``U`` held from ``t``.

    Parameters
    ----------
    c0, a, B, A : arrays
        :func:`arx_blocks`.
    y_hist : (>= na, p) array
        ``y^(t), y^(t-1), ...`` (the regressor outputs of ``A_0``).
    u_hist : (>= nb, m) array
        ``U(t-1), U(t-2), ...``.
    d_f : (p,) array
        The filtered model error, added to predicted outputs that re-enter ``A_0``.
    N : int

    Returns
    -------
    f : (N, p) array
    G : (N, M, p, m) array
    """
    f = np.empty((N, c0.shape[0]))
    G = np.empty((N,) + A.shape)
    for k in range(N):
        _held_step(k, f, G, c0, a, B, A, y_hist, u_hist, d_f)
    return f, G


def steady_state_gain(a, B, A, u):
    """``S_inf = (I - sum_l a_l)^{-1} (sum_l B'_l(u) + F'(u))`` (C3), or ``None`` when the
    model's output recursion is not stable (a root of ``I - sum_l a_l z^-l-1`` on or
    outside the unit circle)."""
    na = a.shape[0]
    p = A.shape[1]
    if na:
        comp = np.zeros((na * p, na * p))
        comp[:p] = np.concatenate(list(a), axis=1)
        comp[p:, :-p] = np.eye((na - 1) * p)
        if not np.all(np.isfinite(comp)) or np.max(np.abs(np.linalg.eigvals(comp))) >= 1:
            return None
    lhs = np.eye(p) - (a.sum(axis=0) if na else 0.0)
    rhs = _slope(A, u) + sum(_slope(B[l], u) for l in range(B.shape[0]))
    try:
        return np.linalg.solve(lhs, rhs)
    except np.linalg.LinAlgError:
        return None


def _signed_size(S, m):
    d = float(np.linalg.det(S))
    return np.sign(d), abs(d) ** (1.0 / m)


def coincidence_point(G, u, S_inf, fraction=None):
    """``N`` of (C3) from ``G`` (K, M, p, m) of :func:`held_input_polynomial` at the
    input ``u`` and the steady-state gain ``S_inf`` (``None``: ``N = 1``)."""
    fraction = FRACTION if fraction is None else fraction
    K, _, p, m = G.shape
    if S_inf is None or p != m:
        return 1
    s_inf, size_inf = _signed_size(S_inf, m)
    if s_inf == 0:
        return 1
    for k in range(K):
        s, size = _signed_size(_slope(G[k], u), m)
        if s == s_inf and size >= fraction * size_inf:
            return k + 1
    return K


def held_inverse_polynomial(theta, p, m, M, na, nb, y_hist, u_hist, d_f, u_prev,
                            fraction=None, max_horizon=None, gate=True):
    """The polynomial ``(c, A)`` whose inverse is (C1) at the coincidence point of (C3),
    and that point ``N``.

    Returns
    -------
    c : (p,) array
    A : (M, p, m) array
    N : int
    """
    max_horizon = MAX_HORIZON if max_horizon is None else max_horizon
    fraction = FRACTION if fraction is None else fraction
    c0, a, B, A = arx_blocks(theta, p, m, M, na, nb)
    S_inf = steady_state_gain(a, B, A, u_prev)
    f = np.empty((max_horizon, p))
    G = np.empty((max_horizon,) + A.shape)
    _held_step(0, f, G, c0, a, B, A, y_hist, u_hist, d_f)
    if S_inf is None or p != m:
        return f[0], G[0], 1
    s_inf, size_inf = _signed_size(S_inf, m)
    s0, size0 = _signed_size(_slope(G[0], u_prev), m)
    if s_inf == 0 or (gate and s0 == s_inf) or (s0 == s_inf and size0 >= fraction
                                                  * size_inf):
        return f[0], G[0], 1
    # the first point of (C3), computed sample by sample up to it
    for k in range(1, max_horizon):
        _held_step(k, f, G, c0, a, B, A, y_hist, u_hist, d_f)
        s, size = _signed_size(_slope(G[k], u_prev), m)
        if s == s_inf and size >= fraction * size_inf:
            return f[k], G[k], k + 1
    return f[-1], G[-1], max_horizon


#: when (C3)'s coincidence point applies: ``"inverse-response"`` (only while the model
#: shows one), ``"sticky"`` (also for ``STICKY`` samples after it last did: a model near
#: the boundary flips from sample to sample), ``"always"``
GATE = "sticky"
#: samples the held inverse stays on after the last inverse response (``"sticky"``)
STICKY = 100
