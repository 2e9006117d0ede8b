"""Inversion of the U-model by Newton-Raphson (paper Eq. 7-12 and the Remarks after it).

Solve ``F(U) = c + sum_j A_j U^j = E`` (Eq. 7, 9) for ``U`` inside box limits::

    U_{k+1} = U_k + H,   H = F'(U_k)^{-1} (E - F(U_k))                (Eq. 11-12)

made robust for a control loop:

* warm start from the previous sample's input, and a global search over a grid of the
  limits when it does not converge (a limit, or the wrong branch of a non-monotone
  polynomial): short probes from the best grid points, then the best probe runs on;
* an iteration cap, a tolerance on ``||F(U) - E||`` and a stop at a stationary point
  (:data:`STALL`);
* damped steps: each step is halved until the residual ``||F(U) - E||_2`` does not grow
  (backtracking; the 2-norm, which the Gauss-Newton / Levenberg-Marquardt step descends,
  so that an unreachable target has a well-defined closest point),
  and no step moves an input by more than ``max_step`` of its range;
* actuator limits: every iterate is projected onto ``[u_min, u_max]``;
* the three singular-Jacobian remedies of the paper's Remarks, selectable:
  ``"pinv"`` (Moore-Penrose pseudoinverse), ``"previous"`` (the inverse of the last
  well-conditioned Jacobian), ``"regularize"`` (``(J'J + lambda I)^{-1} J'``, a
  Levenberg-Marquardt step that also finds the closest reachable point when ``E`` has
  no solution inside the limits; its ``lambda`` adapts, :data:`BOOST_MIN`, which keeps
  the iterations from zig-zagging across a curved valley of the residual).

Non-square models (``p != m``) are solved in the least-squares sense.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from ..params import MAX_NEWTON_ITER, MAX_STEPS, check_fields, param
from ..numeric import dot, solve
from ..model.umodel import UModel

__all__ = ["NewtonOptions", "NewtonResult", "NewtonSolver", "REMEDIES", "grid_size",
           "grid_search", "GRID_MAX_INPUTS", "GRID_CANDIDATES", "PROBE_ITER", "STALL",
           "BOOST_MIN", "BOOST_FLOOR"]

REMEDIES = ("pinv", "previous", "regularize")

#: Newton stops when an iteration lowers the residual by less than this fraction of it
#: (a stationary point: the closest point to an unreachable target, reached in a few
#: iterations instead of the whole iteration cap).
STALL = 1e-6

#: The adaptive Levenberg-Marquardt ``lambda`` of the ``"regularize"`` remedy starts at
#: this fraction of ``trace(J'J) / m`` after a shortened step and grows tenfold per
#: shortened step; full steps shrink it tenfold (to zero below ``BOOST_FLOOR``).
BOOST_MIN = 1e-3
BOOST_FLOOR = 1e-7

#: Newton restarts from this many grid points of the global search (in different
#: basins), and the best result is kept.
GRID_CANDIDATES = 3

#: Each restart first runs this many iterations (a probe); only the probe of least
#: residual, if no worse than the best result so far, then runs on to the iteration cap.
#: Over 16,307 searches of heat-exchanger and random-plant runs, running every restart
#: to the cap (7.4 iterations each) found a result more than 1.5x better than the
#: probes' choice in 163 searches with 2-iteration probes, 94 with 3, 55 with 4.
PROBE_ITER = 3

#: The global search evaluates a grid for at most this many inputs.
GRID_MAX_INPUTS = 4
_GRID_POINTS = (33, 17, 7, 5)


def _norm(F) -> float:
    """``||F||_2``, the merit of the Newton iterations (squares summed in order, as the
    compiled ``_eval_res``; numpy sums 8 or more terms pairwise, so from 8 outputs on the
    two can differ in the last bit)."""
    return math.sqrt(float(np.sum(F * F)))


def grid_size(m: int) -> int:
    """Grid points per input of the global search for ``m`` inputs: 33, 17, 7, 5 for
    1..4 inputs (33, 289, 343, 625 points)."""
    return _GRID_POINTS[m - 1]


def grid_search(c, A, target, u_min, u_max, u_away=None, count=1):
    """Grid points of least ``||F(u) - E||_2`` over the limits, with their residuals.

    ``G = grid_size(m)`` points per input, ``u_min + k (u_max - u_min) / (G - 1)``.
    Returns up to ``count`` points as a list of ``(u, residual)``, best first, each not
    next to (within one grid index on every input of) ``u_away`` or a point picked
    before it: candidates in different basins. The points are visited with the first
    input varying fastest and the first of equal residuals is kept (the compiled
    ``_grid_search`` does the same operations in the same order, so both pick the same
    points).
    """
    deg, p, m = A.shape
    G = grid_size(m)
    span = u_max - u_min
    x = u_min[:, None] + span[:, None] * (np.arange(G) / (G - 1))[None, :]   # (m, G)
    P = np.zeros((p, m, G))            # P[r, i, g] = sum_j A_j[r, i] x_ig^j
    xj = np.ones((m, G))
    for j in range(deg):
        xj = xj * x
        P += A[j][:, :, None] * xj[None, :, :]
    K = G ** m
    gk = (np.arange(K)[None, :] // (G ** np.arange(m))[:, None]) % G        # (m, K)
    F = np.repeat(np.asarray(c, float)[:, None], K, axis=1)
    for i in range(m):
        F = F + P[:, i, gk[i]]
    D = F - np.asarray(target, float)[:, None]
    res = np.sum(D * D, axis=0)           # squared: compared, then one square root
    res[np.isnan(res)] = np.inf           # (an overflowing model) never picked

    def exclude(g):                       # the points within one index of g (_grid_mark)
        res[np.all(np.abs(gk - g[:, None]) <= 1, axis=0)] = np.inf

    if u_away is not None and np.all(np.isfinite(u_away)):
        exclude(np.floor((np.asarray(u_away, float) - u_min) / span * (G - 1) + 0.5))
    picks = []
    for _ in range(count):
        best_k = int(np.argmin(res))      # the first of equal residuals
        if not np.isfinite(res[best_k]):
            break
        g = gk[:, best_k]
        picks.append((x[np.arange(m), g], math.sqrt(float(res[best_k]))))
        exclude(g)
    return picks


@dataclass(frozen=True)
class NewtonOptions:
    """Settings of the Newton-Raphson inverse."""

    max_iter: int = param(20, doc="Newton iterations per sample", min=1,
                          max=MAX_NEWTON_ITER)
    tol: float = param(1e-9, doc="stop when `||F(U) - E||_2 <= tol (1 + ||E||_inf)`",
                       min=0.0, strict_min=True)
    remedy: str = param("regularize", doc="singular-Jacobian remedy: pseudoinverse, the "
                        "previous Jacobian's inverse, or a Levenberg-Marquardt step",
                        choices=REMEDIES)
    regularization: float = param(1e-6, doc="`lambda` of the `regularize` remedy, relative "
                                  "to `trace(J'J) / m`", min=0.0, strict_min=True)
    singular_cond: float = param(1e8, doc="a Jacobian whose condition number exceeds this "
                                 "counts as singular", min=1.0)
    max_step: float = param(0.5, doc="largest move of one input in one iteration, as a "
                            "fraction of its range", min=0.0, strict_min=True)
    restarts: bool = param(True, doc="when the warm start does not converge, restart from "
                           "the best points of a grid over the limits (the right branch "
                           "of a non-monotone polynomial)")
    restart_cooldown: int = param(0, doc="samples without a restart search after one that "
                                  "found nothing better", min=0, max=MAX_STEPS)

    # restarts: evaluate the residual on a grid over the limits (:func:`grid_size` points
    # per input, limits included), restart from the best grid points away from the warm
    # start's result (:data:`GRID_CANDIDATES`, in different basins) for
    # :data:`PROBE_ITER` iterations each, run the best of them on, and keep the best
    # result (more than four inputs: restarts from the centre and from the centre moved a
    # quarter range along each axis). restart_cooldown bounds the compute time of a
    # real-time step when targets sit out of reach (on the heat exchanger, 8 roughly
    # doubles the relative RMSE, still below 0.1).

    def __post_init__(self):
        check_fields(self)


@dataclass(frozen=True)
class NewtonResult:
    """Outcome of one inversion."""

    u: np.ndarray
    """The input found (inside the limits)."""
    residual: float
    """``||F(u) - E||_2`` at ``u``."""
    iterations: int
    converged: bool
    """Residual within tolerance."""
    singular: bool
    """A singular Jacobian was met and a remedy applied."""
    at_limit: bool
    """Some input ended on a limit."""


@dataclass
class NewtonSolver:
    """Newton-Raphson inverse of a U-model with state for the ``"previous"`` remedy."""

    u_min: np.ndarray
    u_max: np.ndarray
    options: NewtonOptions = field(default_factory=NewtonOptions)
    _last_inverse: np.ndarray | None = field(default=None, repr=False)
    _cooldown: int = field(default=0, repr=False)

    def __post_init__(self):
        self.u_min = np.asarray(self.u_min, float)
        self.u_max = np.asarray(self.u_max, float)
        self._span = self.u_max - self.u_min

    def solve(self, c: np.ndarray, A: np.ndarray, target: np.ndarray,
              u0: np.ndarray) -> NewtonResult:
        """Find ``U`` in the limits with ``c + sum_j A_j U^j = target`` (Eq. 7-12).

        Parameters
        ----------
        c, A : arrays
            Polynomial form of the model for this sample (:meth:`UModel.split`).
        target : (p,) array
            ``E(t+1)``, the controller input.
        u0 : (m,) array
            Warm start, normally the previous input.
        """
        warm = best = self._newton(c, A, target, u0)
        if best.converged or not self.options.restarts:
            return best
        if self._cooldown > 0:
            self._cooldown -= 1
            return best
        # probes: PROBE_ITER iterations from every start; only the probe of least
        # residual (the first of equal ones; never a NaN) then runs on to the cap
        opt = self.options
        probe_iter = min(PROBE_ITER, opt.max_iter)
        lead, lead_res = None, math.inf
        for start in self._restart_points(c, A, target, warm):
            res = self._newton(c, A, target, start, probe_iter)
            best = self._better(best, res)
            if best.converged:
                break
            if res.residual < lead_res:
                lead, lead_res = res, res.residual
        if (not best.converged and lead is not None and lead.iterations == probe_iter
                and opt.max_iter > probe_iter and lead_res <= best.residual):
            best = self._better(best, self._newton(c, A, target, lead.u,
                                                   opt.max_iter - probe_iter))
        useful = best.converged or best.residual < 0.99 * warm.residual
        self._cooldown = 0 if useful else self.options.restart_cooldown
        return best

    @staticmethod
    def _better(best: NewtonResult, res: NewtonResult) -> NewtonResult:
        """``res`` if it is clearly better than ``best`` (iterations summed)."""
        if res.residual < best.residual * (1 - 1e-12):
            return NewtonResult(res.u, res.residual, best.iterations + res.iterations,
                                res.converged, best.singular or res.singular, res.at_limit)
        return NewtonResult(best.u, best.residual, best.iterations + res.iterations,
                            best.converged, best.singular, best.at_limit)

    def _restart_points(self, c, A, target, warm):
        """Where to restart Newton after a warm start that did not converge.

        Up to four inputs: the :data:`GRID_CANDIDATES` grid points of least residual
        ``||F(u) - E||_2`` in different basins (not next to each other), away from the
        warm start's result (which already found the best point near it). ``F`` is
        separable, ``F_r(u) = c_r + sum_i P_ri(u_i)`` with ``P_ri`` the polynomial of
        input ``i`` in output ``r`` (Eq. 5), so the grid costs ``p m G`` polynomial
        evaluations and ``p m G^m`` additions. Several candidates, because on a coarse
        grid a steep branch can look worse than a stall elsewhere. More inputs: the
        centre and the centre moved a quarter range along each axis.
        """
        m = self.u_min.size
        if m <= GRID_MAX_INPUTS:
            for u, _ in grid_search(c, A, target, self.u_min, self.u_max, u_away=warm.u,
                                    count=GRID_CANDIDATES):
                yield u
            return
        mid = 0.5 * (self.u_min + self.u_max)
        quarter = 0.25 * self._span
        yield mid
        for i in range(m):
            for s in (-1.0, 1.0):
                e = np.zeros(m)
                e[i] = s
                yield mid + e * quarter

    def _newton(self, c, A, target, u0, max_iter=None) -> NewtonResult:
        """Damped, projected Newton-Raphson from ``u0`` (Eq. 8-12), at most ``max_iter``
        iterations (default: the option's cap)."""
        opt = self.options
        max_iter = opt.max_iter if max_iter is None else max_iter
        u = np.clip(np.asarray(u0, float), self.u_min, self.u_max)
        F = UModel.evaluate(c, A, u) - target
        scale = 1.0 + float(np.max(np.abs(target)))
        res = _norm(F)
        singular = False
        it = 0
        boost = 0.0
        while it < max_iter and res > opt.tol * scale:
            it += 1
            J = UModel.jacobian(A, u)
            # size of the terms summed into J: J ~ 0 by cancellation is singular too
            Jabs = UModel.jacobian(np.abs(A), np.abs(u)).ravel()
            J_scale = math.sqrt(dot(Jabs, Jabs))
            step, was_singular = self._step(J, F, J_scale, boost)
            singular |= was_singular
            # trust region: no input moves more than max_step of its range
            big = np.max(np.abs(step) / (opt.max_step * self._span))
            if big > 1.0:
                step = step / big
            # damping: halve until the residual does not grow
            alpha = 1.0
            for _ in range(8):
                u_new = np.clip(u + alpha * step, self.u_min, self.u_max)
                F_new = UModel.evaluate(c, A, u_new) - target
                res_new = _norm(F_new)
                if res_new <= res:
                    break
                alpha *= 0.5
            # Levenberg-Marquardt: a step that had to be shortened raises lambda for the
            # next one (towards gradient descent), a full step lowers it again
            if alpha < 1.0:
                boost = max(10.0 * boost, BOOST_MIN)
            else:
                boost = 0.1 * boost if boost > BOOST_FLOOR else 0.0
            if res_new > res or np.array_equal(u_new, u):
                break  # no descent left: closest point found (limit or local minimum)
            stalled = res - res_new <= STALL * res
            u, F, res = u_new, F_new, res_new
            if stalled:
                break  # a stationary point (an unreachable target's closest point)
        at_limit = bool(np.any((u <= self.u_min) | (u >= self.u_max)))
        return NewtonResult(u, res, it, res <= opt.tol * scale, singular, at_limit)

    def _step(self, J: np.ndarray, F: np.ndarray, scale: float = 0.0, boost: float = 0.0):
        """Newton correction ``H`` of Eq. 11 with the selected singular remedy.

        ``J`` counts as singular when its smallest singular value is below
        ``max(s_max, scale) / singular_cond``: the condition number, and also a Jacobian
        that is small against ``scale`` (the size of its terms), since the condition
        number of a 1x1 matrix is always 1. ``boost``: the adaptive part of the
        ``"regularize"`` remedy's ``lambda``, relative to ``trace(J'J) / m``.
        """
        opt = self.options
        square = J.shape[0] == J.shape[1]
        try:
            s = np.linalg.svd(J, compute_uv=False)
        except np.linalg.LinAlgError:
            s = np.full(min(J.shape), np.nan)
        ref = max(float(s[0]), scale) if np.all(np.isfinite(s)) else np.inf
        cut = ref / opt.singular_cond
        singular = not np.isfinite(ref) or float(s[-1]) <= cut
        rcond = min(cut / s[0], 1.0) if np.isfinite(ref) and s[0] > 0 else 1.0
        if opt.remedy == "regularize":
            JtJ = dot(J.T[:, None, :], J.T[None, :, :])     # J'J, in the kernels' order
            lam = opt.regularization * max(np.trace(JtJ) / J.shape[1], 1e-300)
            if singular:
                lam = max(lam, 1e-3 * np.trace(JtJ) / J.shape[1], 1e-12)
            lam = max(lam, boost * np.trace(JtJ) / J.shape[1])
            return -solve(JtJ + lam * np.eye(J.shape[1]), dot(J.T, F)), singular
        if opt.remedy == "pinv" or not square:
            return -np.linalg.pinv(J, rcond=rcond) @ F, singular
        # "previous": invert J while it is well conditioned, else reuse the last inverse
        if not singular:
            self._last_inverse = np.linalg.inv(J)
        elif self._last_inverse is None:
            return -np.linalg.pinv(J, rcond=rcond) @ F, True
        return -self._last_inverse @ F, singular
