"""Receding-horizon U-model control: ``N`` inputs chosen against ``N`` predicted outputs.

The one-step inverse of the paper (Eq. 7) chooses ``U(t)`` so that the model's next
output meets the controller input, ``Y_m(t+1)(U) = E(t+1)``. On a plant whose one-step
response has the opposite sign to its steady-state one (a non-minimum-phase zero) that
drives the input the wrong way into a limit, and on a slow plant it asks for a full
input step in one sample. The horizon controller instead chooses the next ``N`` inputs
``U = (U(t), ..., U(t+N-1))`` to minimise (numbered H1-H4 here; the paper has one step)::

    J(U) = sum_{k=1..N} || W_e (E(t+k) - Y_m(t+k)(U)) ||^2
         + lambda sum_{k=0..N-1} || W_u (U(t+k) - U(t+k-1)) ||^2              (H1)

    E(t+k) = r(t+k) - d_f(t)                                               (H2)

subject to ``u_min <= U(t+k) <= u_max`` and, optionally,
``|U(t+k) - U(t+k-1)| <= u_rate_max``. ``W_e = diag(1 / y_range)`` and
``W_u = diag(1 / (u_max - u_min))`` make ``lambda`` (``move_weight``) dimensionless;
``y_range`` is the output range seen in the start-up excitation. ``E(t+k)`` is ERRATA
item 2's controller input with the reference previewed ``k`` samples ahead (``r(t+1)``
held over the horizon when no preview is given).

**Prediction (H3).** ``Y_m(t+k+1) = Theta_0 phi_0(t+k) + sum_j A_j U^j(t+k)`` (Eq. 5,
14-16), with the past outputs in ``phi_0`` taken, beyond ``t``, from the prediction
itself, ``y^(t+k) = Y_m(t+k) + d_f(t)`` (the complementary filter of
:mod:`umodel.control.imc`), and the past inputs from ``U``.

**Derivatives (H4).** The sensitivities ``S_k = dY_m(t+k+1) / dU`` follow the prediction
forward, from the model's analytic derivatives::

    S_k = sum_l Theta_0 (d phi_0 / d y(t+k-l)) S_{k-l-1}
        + sum_l Theta_0 (d phi_0 / d U(t+k-1-l)) e_{k-1-l}
        + F'(U(t+k)) e_k                                                     (H4)

with ``F'`` the Jacobian of Eq. 10 and ``e_i`` the selector of ``U(t+i)``.

**Solver.** Projected Gauss-Newton on the stacked residual of (H1): the variables on a
limit whose gradient points out of the box are held, the Gauss-Newton system is solved
for the others (with the adaptive Levenberg-Marquardt term of
:mod:`umodel.inversion.newton`), the step is projected onto the limits and the rate
bounds (a sequential clip, feasible by construction) and halved until ``J`` decreases.
Warm start: the previous solution shifted by one sample (its last input repeated); the
one-step inverse's input held over the horizon is tried too, and the start of lower
``J`` is kept. The first input is applied.

With ``N = 1`` and ``lambda = 0``, (H1) is ``||W_e (E(t+1) - Y_m(t+1)(U))||^2``, whose
minimiser is the one-step inverse (Eq. 7) when the target is reachable and its
closest point otherwise.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..errors import ParameterError
from ..params import check_fields, param
from ..model import Normalisation, UModel
from ..model.umodel import _powers

__all__ = ["HorizonOptions", "HorizonResult", "HorizonSolver", "UModelPredictor",
           "feature_jacobians", "block_starts"]


def block_starts(horizon: int, moves: int) -> np.ndarray:
    """First sample of each input block: ``i + floor((N - B) (i / B)^2)``,
    ``i = 0..B-1``, ``B = min(N, moves)``: the first block is the applied input alone,
    blocks grow towards the end of the horizon, where the plan matters least; ``B = N``
    gives one block per sample."""
    B = min(horizon, moves)
    i = np.arange(B)
    return i + np.floor((horizon - B) * (i / B) ** 2).astype(int)


@dataclass(frozen=True)
class HorizonOptions:
    """Settings of the receding-horizon controller (``[controller] horizon`` etc.)."""

    horizon: int = param(1, doc="`N`, inputs chosen (and outputs predicted) per sample "
                         "(H1); 1 is the one-step inverse", min=1, max=1000)
    move_weight: float = param(0.0, doc="`lambda` of (H1), on input moves in units of each "
                               "input's range", min=0.0)
    u_rate_max: tuple | None = param(None, kind=tuple, optional=True,
                                     doc="largest input move per sample, input units (one "
                                     "number or one per input; none: no bound)")
    moves: int = param(12, doc="free input moves over the horizon (move blocking: blocks "
                       "one sample long at the start, longer towards the end)", min=1,
                       max=1000)
    max_iter: int = param(8, doc="Gauss-Newton iterations per sample (warm started)",
                          min=1, max=1000)
    tol: float = param(1e-6, doc="stop when an iteration lowers `J` by less than this "
                       "fraction of it", min=0.0, strict_min=True)

    def __post_init__(self):
        check_fields(self)
        if self.u_rate_max is not None and not all(
                np.isfinite(v) and v > 0 for v in self.u_rate_max):
            raise ParameterError("HorizonOptions.u_rate_max", "expected numbers > 0")


@dataclass(frozen=True)
class HorizonResult:
    """Outcome of one horizon solve."""

    u: np.ndarray
    """``U(t)``, the input applied."""
    inputs: np.ndarray
    """(N, m) the whole planned sequence."""
    cost: float
    """``J`` of (H1) at the plan."""
    tracking_cost: float
    """The tracking part of ``J``."""
    iterations: int


def feature_jacobians(model: UModel, y_hist: np.ndarray, u_hist: np.ndarray,
                      norm: Normalisation | None = None):
    """Analytic derivatives of ``phi_0`` (Eq. 14) with respect to the past data.

    Returns
    -------
    Dy : (n0, Ly, p) array
        ``d phi_0 / d y_hist``.
    Du : (n0, Lu, m) array
        ``d phi_0 / d u_hist``.

    Models with their own ``feature_jacobians`` method (e.g. the output-polynomial
    features of :mod:`umodel.control.structure`) provide it; otherwise the ARX part and
    the RBF part of :class:`~umodel.model.UModel` are differentiated here.
    """
    own = getattr(model, "feature_jacobians", None)
    if own is not None:
        return own(y_hist, u_hist, norm)
    return base_feature_jacobians(model, y_hist, u_hist, norm)


def base_feature_jacobians(model: UModel, y_hist, u_hist, norm=None):
    """:func:`feature_jacobians` of the ARX and RBF parts of a plain U-model."""
    p, m, M = model.p, model.m, model.degree
    n0 = model.n_features0
    Ly, Lu = y_hist.shape[0], u_hist.shape[0]
    Dy = np.zeros((n0, Ly, p))
    Du = np.zeros((n0, Lu, m))
    col = 0
    if model.a0.has_arx:
        col = 1
        na, nb = model.a0.na, model.a0.nb
        for l in range(na):
            Dy[col + l * p + np.arange(p), l, np.arange(p)] = 1.0
        col += na * p
        for l in range(nb):
            uj = np.ones(m)
            for j in range(M):
                # feature (lag l, power j+1, input i) = u_i^(j+1): derivative (j+1) u_i^j
                Du[col + (l * M + j) * m + np.arange(m), l, np.arange(m)] = (j + 1) * uj
                uj = uj * u_hist[l]
        col += nb * M * m
    if model.a0.has_rbf:
        nrm = norm or Normalisation.identity(p)
        y = np.asarray(y_hist[0], float)
        g = model.rbf_features(y, nrm)
        z = (y - nrm.offset) / nrm.scale
        w2 = model.a0.rbf_width ** 2
        Dy[col:col + model.n_rbf, 0, :] = (g[:, None] * (-(z[None, :] - model.rbf_centres)
                                                        / w2) / nrm.scale[None, :])
    return Dy, Du


class UModelPredictor:
    """The U-model run ``N`` samples ahead from the controller's past data (H3, H4).

    Parameters
    ----------
    model : UModel
    theta : (p, n) array
    norm : Normalisation
    y_hist : (Ly, p) array
        Past regressor outputs, row 0 ``y^(t)``.
    u_hist : (Lu, m) array
        Past inputs, row 0 ``U(t-1)``.
    d_f : (p,) array
        Filtered model error, added to predicted outputs that re-enter ``A_0``.
    """

    def __init__(self, model: UModel, theta, norm, y_hist, u_hist, d_f):
        self.model = model
        self.theta = np.asarray(theta, float)
        self.norm = norm
        self.y_hist = np.asarray(y_hist, float)
        self.u_hist = np.asarray(u_hist, float)
        self.d_f = np.asarray(d_f, float)
        n0 = model.n_features0
        self.theta0 = self.theta[:, :n0]
        _, self.A = model.split(self.theta, np.zeros(n0))
        # the A_0 features are linear in past outputs (plain ARX, no RBF / output powers):
        # their derivative with respect to y is constant, computed once
        self.linear_y = (not model.a0.has_rbf
                         and getattr(model, "feature_jacobians", None) is None)

    def predict(self, U: np.ndarray, sensitivities: bool = False):
        """``Y_m(t+1..t+N)`` (N, p) for inputs ``U`` (N, m), and with ``sensitivities``
        also ``S`` (N, p, N, m), ``S[k, :, i, :] = dY_m(t+k+1) / dU(t+i)`` (H4)."""
        if self.linear_y:
            return self._predict_linear(U, sensitivities)
        return self._predict_general(U, sensitivities)

    def _linear_blocks(self):
        """``c``, ``a_l`` (na, p, p) and ``B_l`` (nb, M, p, m) of an ARX ``A_0`` (Eq. 14)."""
        model, th0 = self.model, self.theta0
        p, m, M = model.p, model.m, model.degree
        na, nb = model.a0.na, model.a0.nb
        c = th0[:, 0].copy()
        a = np.stack([th0[:, 1 + l * p:1 + (l + 1) * p] for l in range(na)]) \
            if na else np.zeros((0, p, p))
        col = 1 + na * p
        B = np.zeros((nb, M, p, m))
        for l in range(nb):
            for j in range(M):
                B[l, j] = th0[:, col + (l * M + j) * m: col + (l * M + j + 1) * m]
        return c, a, B

    def _predict_linear(self, U, sensitivities):
        """(H3)-(H4) for ``A_0`` linear in past outputs: the input terms for all samples
        at once, then the output recursion ``Y_m(t+k+1) = w_k + sum_l a_l y^(t+k-l)``."""
        if not hasattr(self, "_blocks"):
            self._blocks = self._linear_blocks()
        c, a, B = self._blocks
        A = self.A
        M, p, m = A.shape
        N = U.shape[0]
        Lu, Ly = self.u_hist.shape[0], self.y_hist.shape[0]
        na, nb = a.shape[0], B.shape[0]
        Ue = np.vstack([self.u_hist[::-1], U])             # u(t-Lu) ... u(t+N-1)
        Up = _powers(Ue, M)                                 # (M, Lu + N, m)
        w = c[None, :] + np.einsum("jrq,jnq->nr", A, Up[:, Lu:])
        idx = Lu + np.arange(N)
        for l in range(nb):
            w += np.einsum("jrq,jnq->nr", B[l], Up[:, idx - 1 - l])
        Yb = np.vstack([self.y_hist[::-1], np.zeros((N, p))])
        ym = np.empty((N, p))
        for k in range(N):
            v = w[k].copy()
            for l in range(na):
                v += a[l] @ Yb[Ly + k - 1 - l]
            ym[k] = v
            Yb[Ly + k] = v + self.d_f
        if not sensitivities:
            return ym
        # direct terms: dF/dU(t+k) (Eq. 10) and the lagged input powers' derivatives
        Dp = np.arange(1, M + 1)[:, None, None] * np.vstack([np.ones((1,) + Ue.shape),
                                                             Up[:-1]])   # j u^(j-1)
        S = np.zeros((N, p, N, m))
        ks = np.arange(N)
        S[ks, :, ks, :] = np.einsum("jrq,jnq->nrq", A, Dp[:, Lu:])
        for l in range(nb):
            k = ks[ks - 1 - l >= 0]
            S[k, :, k - 1 - l, :] += np.einsum("jrq,jnq->nrq", B[l], Dp[:, Lu + k - 1 - l])
        # (np.dot on the flattened block: what np.tensordot(a_l, S, axes=(1, 0)) does,
        # without its Python-level reshaping, which dominated the prediction's cost)
        flat = S.reshape(N, p, N * m)
        for k in range(1, N):
            for l in range(min(na, k)):
                flat[k] += np.dot(a[l], flat[k - 1 - l])
        return ym, S

    def _predict_general(self, U, sensitivities):
        """(H3)-(H4) through :meth:`UModel.features0` and :func:`feature_jacobians`."""
        model, th0, A = self.model, self.theta0, self.A
        N, m = U.shape
        p = model.p
        Yh, Uh = self.y_hist.copy(), self.u_hist.copy()
        Ly, Lu = Yh.shape[0], Uh.shape[0]
        ym = np.empty((N, p))
        S = np.zeros((N, p, N, m)) if sensitivities else None
        flat = None if S is None else S.reshape(N, p, N * m)   # a view: np.dot as in
        Gy = None                                              # _predict_linear
        for k in range(N):
            phi0 = model.features0(Yh, Uh, self.norm)
            u = U[k]
            ym[k] = UModel.evaluate(th0 @ phi0, A, u)
            if sensitivities:
                Dy, Du = feature_jacobians(model, Yh, Uh, self.norm)
                if Gy is None or not self.linear_y:
                    Gy = np.einsum("rn,nlq->rlq", th0, Dy)
                Gu = np.einsum("rn,nlq->rlq", th0, Du)
                s = S[k]
                for l in range(min(Ly, k)):
                    flat[k] += np.dot(Gy[:, l, :], flat[k - l - 1])
                for l in range(min(Lu, k)):
                    s[:, k - 1 - l, :] += Gu[:, l, :]
                s[:, k, :] += UModel.jacobian(A, u)
            Yh = np.vstack([(ym[k] + self.d_f)[None, :], Yh[:-1]])
            Uh = np.vstack([u[None, :], Uh[:-1]])
        return (ym, S) if sensitivities else ym


class HorizonSolver:
    """Projected Gauss-Newton solver of (H1), warm started from its last plan.

    The variables are the block inputs ``V`` (B, m), ``U = K V`` with ``K`` the 0/1
    block matrix of :func:`block_starts`.

    Parameters
    ----------
    u_min, u_max : (m,) arrays
    options : HorizonOptions
    max_step : float
        Largest move of one input in one iteration, as a fraction of its range.
    """

    def __init__(self, u_min, u_max, options: HorizonOptions, max_step: float = 0.5):
        self.u_min = np.asarray(u_min, float)
        self.u_max = np.asarray(u_max, float)
        self.span = self.u_max - self.u_min
        self.options = options
        self.max_step = max_step
        m = self.u_min.size
        N = options.horizon
        self.rate = (None if options.u_rate_max is None
                     else np.broadcast_to(np.asarray(options.u_rate_max, float), (m,)))
        self.starts = block_starts(N, options.moves)
        B = self.starts.size
        # block of each sample, and the block matrix in the flat (sample, input) layout
        self.block_of = np.searchsorted(self.starts, np.arange(N), side="right") - 1
        K = np.zeros((N, B))
        K[np.arange(N), self.block_of] = 1.0
        self.K = np.kron(K, np.eye(m))                       # (N m, B m)
        lam = options.move_weight
        # moves dU_k = U_k - U_{k-1} (U_{-1} = u_prev) in range units, times sqrt(lambda)
        D = np.eye(N * m) - np.eye(N * m, k=-m)
        self._Ju = (math.sqrt(lam) * D / np.tile(self.span, N)[:, None]) @ self.K
        self.plan: np.ndarray | None = None

    # --------------------------------------------------------------- pieces
    def expand(self, V: np.ndarray) -> np.ndarray:
        """``U = K V``: the (N, m) inputs of block inputs ``V`` (B, m)."""
        return V[self.block_of]

    def project(self, V: np.ndarray, u_prev: np.ndarray) -> np.ndarray:
        """Onto the limits and (when set) the rate bounds, one block after the other (a
        block's inputs are equal, so only the moves between blocks are bounded)."""
        V = np.clip(V, self.u_min, self.u_max)
        if self.rate is None:
            return V
        out = np.empty_like(V)
        last = u_prev
        for b in range(V.shape[0]):
            lo = np.maximum(self.u_min, last - self.rate)
            hi = np.minimum(self.u_max, last + self.rate)
            out[b] = np.clip(V[b], lo, hi)
            last = out[b]
        return out

    def _residual(self, predictor, V, targets, u_prev, w_e, sensitivities=False):
        lam = self.options.move_weight
        U = self.expand(V)
        N, m = U.shape
        if sensitivities and getattr(predictor, "directional", False):
            # a predictor that differentiates along the block directions itself
            ym, SK = predictor.predict_directional(U, self.K)
            Re = ((targets - ym) * w_e).reshape(-1)
            dU = np.diff(np.vstack([u_prev[None, :], U]), axis=0)
            Ru = (math.sqrt(lam) * dU / self.span).reshape(-1)
            return Re, Ru, -SK * np.tile(w_e, N)[:, None], self._Ju
        out = predictor.predict(U, sensitivities)
        ym, S = out if sensitivities else (out, None)
        Re = ((targets - ym) * w_e).reshape(-1)
        dU = np.diff(np.vstack([u_prev[None, :], U]), axis=0)
        Ru = (math.sqrt(lam) * dU / self.span).reshape(-1)
        if not sensitivities:
            return Re, Ru
        p = ym.shape[1]
        Je = -(S * w_e[None, :, None, None]).reshape(N * p, N * m) @ self.K
        return Re, Ru, Je, self._Ju

    def cost(self, predictor, V, targets, u_prev, w_e) -> float:
        """``J`` of (H1) at the block inputs ``V``."""
        Re, Ru = self._residual(predictor, V, targets, u_prev, w_e)
        return float(Re @ Re + Ru @ Ru)

    # ---------------------------------------------------------------- solve
    def solve(self, predictor: UModelPredictor, targets: np.ndarray, u_prev: np.ndarray,
              y_range: np.ndarray, seed: np.ndarray | None = None) -> HorizonResult:
        """Choose ``U(t..t+N-1)``; return the plan and ``U(t)``.

        Parameters
        ----------
        predictor : UModelPredictor
            Or any object with ``predict(U) -> Y`` and either ``predict(U, True) ->
            (Y, S)`` or, with ``directional = True``, ``predict_directional(U, K) ->
            (Y, dY/dV)``.
        targets : (N, p) array
            ``E(t+1..t+N)`` of (H2).
        u_prev : (m,) array
            ``U(t-1)``, the input being applied now.
        y_range : (p,) array
            Output scale of ``W_e``.
        seed : (m,) array, optional
            Another start: this input held over the horizon (the one-step inverse's).
        """
        opt = self.options
        N = opt.horizon
        m = u_prev.size
        B = self.starts.size
        w_e = 1.0 / np.maximum(np.asarray(y_range, float), 1e-12)
        if self.plan is None or self.plan.shape != (N, m):
            V = np.tile(u_prev, (B, 1))
        else:
            shifted = np.vstack([self.plan[1:], self.plan[-1:]])
            V = shifted[self.starts]
        V = self.project(V, u_prev)
        f = self.cost(predictor, V, targets, u_prev, w_e)
        if seed is not None:
            V2 = self.project(np.tile(np.asarray(seed, float), (B, 1)), u_prev)
            f2 = self.cost(predictor, V2, targets, u_prev, w_e)
            if f2 < f:
                V, f = V2, f2
        lo_t, hi_t = np.tile(self.u_min, B), np.tile(self.u_max, B)
        span_t = np.tile(self.span, B)
        boost = 0.0
        it = 0
        for it in range(1, opt.max_iter + 1):
            Re, Ru, Je, Ju = self._residual(predictor, V, targets, u_prev, w_e, True)
            g = Je.T @ Re + Ju.T @ Ru
            x = V.reshape(-1)
            # projected Newton: hold the variables a limit stops (gradient points out)
            free = ~(((x <= lo_t) & (g > 0)) | ((x >= hi_t) & (g < 0)))
            if not np.any(free):
                break
            H = Je.T @ Je + Ju.T @ Ju
            Hf = H[np.ix_(free, free)]
            scale = max(float(np.trace(Hf)) / Hf.shape[0], 1e-300)
            lam = max(1e-9, boost) * scale
            step = np.zeros_like(x)
            try:
                step[free] = -np.linalg.solve(Hf + lam * np.eye(Hf.shape[0]), g[free])
            except np.linalg.LinAlgError:
                break
            big = float(np.max(np.abs(step) / (self.max_step * span_t)))
            if big > 1.0:
                step = step / big
            alpha, improved = 1.0, False
            for _ in range(16):
                Vn = self.project((x + alpha * step).reshape(B, m), u_prev)
                fn = self.cost(predictor, Vn, targets, u_prev, w_e)
                if fn < f:
                    improved = True
                    break
                alpha *= 0.5
            boost = max(10.0 * boost, 1e-3) if alpha < 1.0 else 0.1 * boost
            if not improved:
                break
            # a shortened step's small decrease is no sign of a minimum (a flat start,
            # e.g. a zero derivative): only a full step's is
            done = alpha == 1.0 and f - fn <= opt.tol * f
            V, f = Vn, fn
            if done:
                break
        U = self.expand(V)
        self.plan = U
        Re, _ = self._residual(predictor, V, targets, u_prev, w_e)
        return HorizonResult(U[0].copy(), U, f, float(Re @ Re), it)

    def reset(self):
        """Forget the last plan (the next solve starts from the input held)."""
        self.plan = None
