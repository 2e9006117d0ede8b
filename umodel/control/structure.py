"""The U-model's structure chosen from data: degree, lags and ``A_0`` features.

:class:`OutputPolyUModel` widens the ``A_0`` of Eq. 14 with terms nonlinear in past
outputs: every monomial of degree 2 .. ``y_degree`` in the normalised past outputs
``z = (y(t-l) - offset) / scale`` of the first ``y_lags`` lags (the offset and scale of
the start-up excitation's output range, as for the RBF part). The model stays linear in
its parameters (Eq. 16), so LMS, RLS and the analysis of Sections 4-5 apply unchanged.

:func:`select_structure` picks, at the end of the start-up excitation, the candidate of
least held-out one-step prediction error::

    V(s) = sum_i mean_{t in validation} (y_i(t) - Theta_s phi_s(t-1))^2 / var(y_i)   (T1)

with ``Theta_s`` the least-squares fit of candidate ``s`` on the first
``1 - VALIDATION`` of the excitation samples (a ridge of ``RIDGE`` times the mean
regressor power keeps the fit defined) and ``V`` taken on the rest, in time order.
Among the candidates within ``1 + TIE`` of the least ``V``, the one with the fewest
parameters wins (numbered T1 here; the paper fixes the structure by hand).

Guard (T2). The configured structure is always a candidate, and another one replaces it
only when its ``V`` is below ``1 - GUARD`` times the configured one's: a one-step
prediction error a little lower on 30% of a short, noisy start-up is no evidence that
a structure controls better (an even degree fitted to an odd input map predicts about
as well over the excitation band and cannot reach targets of one sign).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from itertools import combinations_with_replacement

import numpy as np

from ..model.umodel import A0Spec, Normalisation, UModel

__all__ = ["OutputPolyUModel", "StructureChoice", "candidate_models", "select_structure",
           "regressor_matrix", "largest_candidate", "histories", "replay", "select_length",
           "grows", "grow_input_lags", "VALIDATION", "TIE", "RIDGE", "GUARD"]

#: share of the excitation samples (the last ones) held out for validation
VALIDATION = 0.3
#: candidates within this fraction of the least validation error count as tied
TIE = 0.02
#: a candidate replaces the configured structure only below ``1 - GUARD`` of its ``V`` (T2)
GUARD = 0.25
#: ridge of the least-squares fits, relative to the mean squared regressor entry
RIDGE = 1e-8


@dataclass(frozen=True)
class OutputPolyUModel(UModel):
    """A U-model whose ``A_0`` also has monomials of the past outputs (module doc)."""

    y_degree: int = 2
    """Highest total degree of the output monomials (>= 2)."""
    y_lags: int = 1
    """Past outputs in the monomials, ``y(t-1) .. y(t-y_lags)`` (at most ``max(na, 1)``)."""

    def __post_init__(self):
        super().__post_init__()
        if self.y_degree < 2 or self.y_lags < 1:
            raise ValueError("OutputPolyUModel: y_degree >= 2 and y_lags >= 1 required")
        if self.y_lags > max(self.a0.na, 1):
            raise ValueError("OutputPolyUModel: y_lags must be <= max(output_lags, 1)")

    @property
    def monomials(self) -> list[tuple[int, ...]]:
        """Each monomial as the tuple of the flat ``(lag, output)`` indices it multiplies."""
        n = self.y_lags * self.p
        out = []
        for d in range(2, self.y_degree + 1):
            out.extend(combinations_with_replacement(range(n), d))
        return out

    @property
    def n_poly(self) -> int:
        return len(self.monomials)

    @property
    def n_features0(self) -> int:
        return self.n_arx + self.n_poly + self.n_rbf

    def _z(self, y_hist, norm):
        nrm = norm or Normalisation.identity(self.p)
        y = np.asarray(y_hist[:self.y_lags], float)
        return ((y - nrm.offset) / nrm.scale).reshape(-1), np.tile(nrm.scale, self.y_lags)

    def features0(self, y_hist, u_hist, norm=None):
        """``phi_0`` of Eq. 14 with the output monomials after the ARX part."""
        base = UModel.features0(self, y_hist, u_hist, norm)
        z, _ = self._z(y_hist, norm)
        poly = np.array([np.prod(z[list(mo)]) for mo in self.monomials])
        n = self.n_arx
        return np.concatenate([base[:n], poly, base[n:]])

    def feature_jacobians(self, y_hist, u_hist, norm=None):
        """``d phi_0 / d y_hist`` and ``d phi_0 / d u_hist`` (for the horizon controller)."""
        from .horizon import base_feature_jacobians
        plain = UModel(self.p, self.m, self.degree, self.a0)
        Dy0, Du0 = base_feature_jacobians(plain, y_hist, u_hist, norm)
        n, K = self.n_arx, self.n_poly
        Dy = np.zeros((self.n_features0,) + Dy0.shape[1:])
        Du = np.zeros((self.n_features0,) + Du0.shape[1:])
        Dy[:n], Du[:n] = Dy0[:n], Du0[:n]
        Dy[n + K:], Du[n + K:] = Dy0[n:], Du0[n:]
        z, scale = self._z(y_hist, norm)
        for r, mo in enumerate(self.monomials):
            for pos, idx in enumerate(mo):
                rest = list(mo[:pos]) + list(mo[pos + 1:])
                lag, out = divmod(idx, self.p)
                Dy[n + r, lag, out] += np.prod(z[rest]) / scale[idx]
        return Dy, Du

    def describe(self) -> dict:
        d = describe(UModel(self.p, self.m, self.degree, self.a0))
        d.update({"output_monomial_degree": self.y_degree, "output_monomial_lags":
                  self.y_lags, "parameters_per_output": self.n_features})
        return d


def describe(model: UModel) -> dict:
    """The structure of ``model`` as the ``structure`` entry of a run's summary."""
    own = getattr(model, "describe", None)
    if own is not None and type(model) is not UModel:
        return own()
    return {"degree": model.degree, "a0": model.a0.kind, "output_lags": model.a0.na,
            "input_lags": model.a0.nb, "output_monomial_degree": 0,
            "parameters_per_output": model.n_features}


@dataclass(frozen=True)
class StructureChoice:
    """The outcome of :func:`select_structure`."""

    model: UModel
    validation_error: float
    """``V`` of (T1) of the chosen candidate."""
    table: list = field(default_factory=list)
    """``(description, V)`` of every candidate tried."""


def candidate_models(p: int, m: int, degrees=(1, 2, 3, 4, 5), output_lags=(1, 2, 3),
                     input_lags=(0, 1, 2), y_degrees=(0, 2, 3)) -> list[UModel]:
    """The candidate structures: every combination; ``y_degree`` 0 is the plain ARX
    ``A_0``, otherwise the output monomials of the first two lags (one for one lag)."""
    out = []
    for M in degrees:
        for na in output_lags:
            for nb in input_lags:
                a0 = A0Spec("arx", na, nb)
                for yd in y_degrees:
                    if yd == 0:
                        out.append(UModel(p, m, M, a0))
                    else:
                        out.append(OutputPolyUModel(p, m, M, a0, y_degree=yd,
                                                    y_lags=min(2, max(na, 1))))
    return out


def largest_candidate(p: int, m: int, **kw) -> UModel:
    """The candidate with the most parameters (it sets the start-up's length)."""
    return max(candidate_models(p, m, **kw), key=lambda mo: mo.n_features)


def select_length(p: int, m: int, hold: int = 0) -> int:
    """Start-up samples when the structure is chosen from them: ``clip(6 n, 120, 300)``
    with ``n`` the largest candidate's parameters per output, kept within the first two
    thirds of the first reference hold (never below ``2 n``) when there is one, so that
    the loop closes on a constant set point and settles before the first step."""
    n = largest_candidate(p, m).n_features
    length = int(np.clip(6 * n, 120, 300))
    if hold > 0:
        length = min(length, max(hold - hold // 3, 2 * n))
    return length


def regressor_matrix(model: UModel, Y: np.ndarray, U: np.ndarray, u_rest: np.ndarray,
                     norm: Normalisation | None):
    """The regressors ``phi(s)`` (Eq. 15) that predict ``Y[s+1]`` from the data.

    ``Y`` (T + 1, p) holds ``y(0..T)`` and ``U`` (T, m) the inputs ``U(0..T-1)``; the
    histories before ``t = 0`` hold ``y(0)`` and ``u_rest``, as the controller's do.
    Returns ``Phi`` (T, n), row ``s`` predicting ``Y[s + 1]``.
    """
    if grows(model):
        return _arx_regressor_matrix(model, np.asarray(Y, float), np.asarray(U, float),
                                     np.asarray(u_rest, float))
    T = U.shape[0]
    rows = []
    for s in range(T):
        y_hist, u_hist = histories(model, Y, U, u_rest, s)
        rows.append(model.regressor(model.features0(y_hist, u_hist, norm), U[s]))
    return np.array(rows)


def _arx_regressor_matrix(model: UModel, Y, U, u_rest):
    """:func:`regressor_matrix` of a plain ARX U-model, every row at once: the same
    histories (:func:`histories`) and the same products for the powers
    (``umodel.model.umodel._powers``), so the same numbers as row by row."""
    from ..model.umodel import _powers
    T, na, nb, M = U.shape[0], model.a0.na, model.a0.nb, model.degree
    s = np.arange(T)
    parts = [np.ones((T, 1))]
    if na:
        parts.append(Y[np.maximum(s[:, None] - np.arange(na)[None, :], 0)].reshape(T, -1))
    if nb:
        U_ext = np.vstack([np.tile(u_rest, (nb, 1)), U])        # U_ext[nb + k] = U[k]
        Uh = U_ext[nb + s[:, None] - 1 - np.arange(nb)[None, :]]        # (T, nb, m)
        parts.append(_powers(Uh, M).transpose(1, 2, 0, 3).reshape(T, -1))
    parts.append(_powers(U, M).transpose(1, 0, 2).reshape(T, -1))
    return np.concatenate(parts, axis=1)


def select_structure(Y: np.ndarray, U: np.ndarray, u_rest: np.ndarray,
                     norm: Normalisation | None, candidates: list[UModel],
                     fixed: UModel | None = None, guard: float | None = None
                     ) -> StructureChoice:
    """The candidate of least held-out one-step prediction error (T1).

    Parameters
    ----------
    Y : (T + 1, p) array
        Measured outputs ``y(0..T)`` of the excitation.
    U : (T, m) array
        Inputs ``U(0..T-1)``.
    u_rest : (m,) array
        The input before ``t = 0``.
    norm : Normalisation
        Output normalisation of the monomial and RBF features.
    candidates : list of UModel
    fixed : UModel, optional
        The configured structure (T2): added to the candidates, and kept unless another
        one's ``V`` is below ``1 - guard`` times its own.
    guard : float, optional
        Default :data:`GUARD`.
    """
    guard = GUARD if guard is None else guard
    if fixed is not None and fixed not in candidates:
        candidates = [fixed] + list(candidates)
    T = U.shape[0]
    n_val = max(1, int(round(VALIDATION * T)))
    n_fit = T - n_val
    target = Y[1:]
    var = np.maximum(np.var(target, axis=0), 1e-12)
    table = []
    for model in candidates:
        if model.n_features >= n_fit:
            continue
        V = _validation_error(regressor_matrix(model, Y, U, u_rest, norm), target, var, n_fit)
        if V is not None:
            table.append((model, V))
    if not table:
        return StructureChoice(candidates[0], float("nan"), [])
    return _choose(table, fixed, guard)


def grows(model: UModel) -> bool:
    """Whether :func:`grow_input_lags` may lengthen ``model``'s input memory: a plain
    U-model whose ``A_0`` is the ARX part alone (the models the compiled horizon covers)."""
    return type(model) is UModel and model.a0.kind == "arx"


def _lag_columns(model: UModel, nb: int) -> np.ndarray:
    """The columns of ``model``'s regressor (Eq. 15) that the same model with ``nb <=
    model.a0.nb`` input lags has, in its order: ``phi_0 = [1; y(t)..y(t-na+1); the
    powers of the lagged inputs, lag by lag]`` (Eq. 14), so the first ``nb`` lags are a
    prefix of the lagged part, and the powers of ``U(t)`` close the regressor."""
    head = 1 + model.a0.na * model.p
    per_lag = model.degree * model.m
    n0 = model.n_features0
    return np.r_[0:head + nb * per_lag, n0:model.n_features]


def grow_input_lags(model: UModel, Y: np.ndarray, U: np.ndarray, u_rest: np.ndarray,
                    norm: Normalisation | None, max_lags: int, guard: float
                    ) -> StructureChoice:
    """The input lags of ``A_0``, from ``model``'s own up to ``max_lags``, of least held-out
    one-step prediction error (T1) on the data ``Y``, ``U`` (as :func:`select_structure`;
    the supervisor's hand-over, S6 of :mod:`umodel.control.supervisor`).

    Only longer input memories are candidates: they are what a plant with dead time, or a
    non-minimum-phase response that the past outputs alone do not carry, needs of a model
    that predicts ``N`` samples ahead. ``model`` is kept unless a candidate's ``V`` is below
    ``1 - guard`` times its own (T2). The candidates' regressors are the columns of the
    longest one's (:func:`_lag_columns`), built once.
    """
    nb0 = model.a0.nb
    T = U.shape[0]
    n_fit = T - max(1, int(round(VALIDATION * T)))
    if not grows(model) or max_lags <= nb0 or model.n_features >= n_fit:
        return StructureChoice(model, float("nan"), [])     # (too few samples to choose)
    def with_lags(nb):
        return UModel(model.p, model.m, model.degree, A0Spec("arx", model.a0.na, nb))
    longest = with_lags(max_lags)
    Phi_all = regressor_matrix(longest, Y, U, u_rest, norm)
    target = Y[1:]
    var = np.maximum(np.var(target, axis=0), 1e-12)
    table = []
    for nb in range(nb0, max_lags + 1):
        cand = model if nb == nb0 else with_lags(nb)
        if cand.n_features >= n_fit:
            break
        Phi = Phi_all[:, _lag_columns(longest, nb)]
        V = _validation_error(Phi, target, var, n_fit)
        if V is not None:
            table.append((cand, V))
    return _choose(table, model, guard)


def _validation_error(Phi, target, var, n_fit):
    """``V`` of (T1) for the regressors ``Phi`` (None when the fit is not defined)."""
    X, Z = Phi[:n_fit], target[:n_fit]
    ridge = RIDGE * max(float(np.mean(X * X)), 1e-300)
    G = X.T @ X + ridge * n_fit * np.eye(Phi.shape[1])
    try:
        theta = np.linalg.solve(G, X.T @ Z).T
    except np.linalg.LinAlgError:
        return None
    err = target[n_fit:] - Phi[n_fit:] @ theta.T
    V = float(np.sum(np.mean(err * err, axis=0) / var))
    return V if np.isfinite(V) else None


def _choose(table, fixed, guard) -> StructureChoice:
    """The choice of (T1) among ``table``'s ``(model, V)``, with the guard (T2) for the
    configured ``fixed``."""
    if not table:
        return StructureChoice(fixed, float("nan"), [])
    v_min = min(v for _, v in table)
    tied = [(mo, v) for mo, v in table if v <= (1 + TIE) * v_min]
    model, V = min(tied, key=lambda mv: (mv[0].n_features, mv[1]))
    v_fixed = [v for mo, v in table if fixed is not None and mo == fixed]
    if v_fixed and not V < (1 - guard) * v_fixed[0]:                                # T2
        model, V = fixed, v_fixed[0]
    return StructureChoice(model, V, [(describe(mo), v) for mo, v in table])


def histories(model: UModel, Y: np.ndarray, U: np.ndarray, u_rest: np.ndarray, s: int):
    """The controller's past data at sample ``s`` of the excitation: ``y_hist`` rows
    ``y(s), y(s-1), ...`` (``y(0)`` before the start) and ``u_hist`` rows
    ``U(s-1), U(s-2), ...`` (``u_rest`` before the start)."""
    Ly = max(model.a0.na, 1, getattr(model, "y_lags", 1))
    Lu = max(model.a0.nb, 1)
    y_hist = np.array([Y[max(s - j, 0)] for j in range(Ly)])
    u_hist = np.array([U[s - 1 - j] if s - 1 - j >= 0 else u_rest for j in range(Lu)])
    return y_hist, u_hist


def replay(model: UModel, Y, U, u_rest, norm, estimator: str, learning_rate: float,
           rls_p0: float, rate=None, feedback_filter: float = 1.0):
    """Run the estimator from ``Theta(0) = 0`` over the excitation data with ``model``.

    The state is what the controller would hold at the last excitation sample ``T - 1``
    had it used ``model`` from the start: every update (Eq. 17) up to the one predicting
    ``y(T - 1)``; the update with ``y(T)`` is the controller's next step.

    Returns
    -------
    (estimator state, phi(T-1), y_m(T), d_f, y_hist, u_hist)
        ``y_hist``, ``u_hist`` as :func:`histories` at ``T - 1``.
    """
    from ..estimation import LMSState, RLSState, eta_of, lms_update, rls_update
    T = U.shape[0]
    Phi = regressor_matrix(model, Y, U, u_rest, norm)
    theta = model.zeros()
    est = RLSState.initial(theta, rls_p0) if estimator == "rls" else LMSState(theta)
    d_f = np.zeros(model.p)
    for s in range(T - 1):
        phi = Phi[s]
        e = Y[s + 1] - est.theta @ phi
        d_f = d_f + feedback_filter * (e - d_f)
        if estimator == "rls":
            new = rls_update(est, phi, e, learning_rate)
        else:
            # the y' rules take y' = 1 while the loop is open (ERRATA 8, imc module doc)
            new = lms_update(est, phi, e, rate(eta_of(phi), np.ones(model.p)))
        if np.all(np.isfinite(new.theta)):
            est = new
    y_hist, u_hist = histories(model, Y, U, u_rest, T - 1)
    return est, Phi[T - 1], est.theta @ Phi[T - 1], d_f, y_hist, u_hist
