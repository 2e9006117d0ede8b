"""The paper's Sections 4-5 measured on a run: energy ratios, lossless map, small gain.

For each LMS-family update at step ``t`` (regressor ``phi = phi(t-1)``, rate ``mu``,
``eta = 1/||phi||^2``, a-priori error ``e``), per output row ``i``, with the true
parameters ``Theta`` (known for ``plant.type = "umodel"``) and ``Theta~ = Theta - Theta^``:

* ``e_a = Theta~(t) phi`` (Eq. 19), ``e_p = Theta~(t+1) phi`` (Eq. 20),
  ``v~ = e - e_a`` (Eq. 23; equal to the noise by ERRATA item 5);
* Eq. 28 ratio ``(||Theta~(t+1)||^2 + mu e_a^2) / (||Theta~(t)||^2 + mu v~^2)``: at most 1
  whenever ``mu <= eta`` (a contraction);
* Eq. 32 ratio ``(||Theta~(t+1)||^2 + eta e_a^2) / (||Theta~(t)||^2 + eta e_p^2)``: exactly 1
  for every ``mu`` (lossless, ERRATA item 7);
* feedback gain of Eq. 35, ``|1 - (mu/eta) y'|``, with ``y' = 1`` (the exact mean-value
  factor, ERRATA item 8) and, as the paper takes it, ``y'`` the model derivative of Eq. 37;
  ``Delta(N)`` is its maximum over the run.

The learning-rate bounds and how often each held: ``mu < eta`` (Eq. 28), ``mu < 2 eta``
(Eq. 36 with ``y' = 1``), ``mu y' < 2 eta`` (Eq. 36 with the model's ``y'``), and
``mu < 2 eta y'`` (Eq. 38 as printed).
"""

from __future__ import annotations

import numpy as np

__all__ = ["energy_analysis", "CONTRACTION_TOL"]

#: an Eq. 28 ratio above ``1 + CONTRACTION_TOL`` with ``mu < eta`` is a violation
CONTRACTION_TOL = 1e-9


def _fraction(mask):
    return None if mask.size == 0 else float(np.mean(mask))


def energy_analysis(result, true_theta: np.ndarray | None = None) -> dict:
    """Energy and small-gain quantities of a run (see the module docstring).

    Parameters
    ----------
    result : SimulationResult
        A run of the U-model IMC, with parameters and regressors recorded.
    true_theta : (p, n) array, optional
        True parameters in the model's layout; without them the Eq. 28 and Eq. 32 ratios
        cannot be formed and are reported as ``None``.
    """
    th, phis, mu = result.parameters, result.regressors, result.mu
    out = {"updates": 0, "true_parameters_known": true_theta is not None}
    if th is None or phis is None:
        out["error"] = "no parameter history (not a U-model run)"
        return out
    updated = result.flags["updated"].copy()
    updated[0] = False
    t_idx = np.flatnonzero(updated & np.all(np.isfinite(mu), axis=1))
    # the update at t used phi(t-1) and moved theta(t-1) -> theta(t)
    phi = phis[t_idx - 1]
    mu_u = mu[t_idx]
    eta = result.eta[t_idx]
    yp = result.yprime[t_idx]
    out["updates"] = int(t_idx.size)
    if t_idx.size == 0 and not np.any(np.isfinite(mu)):
        out["note"] = ("no LMS-family update in this run (the estimator has no learning "
                       "rate mu, e.g. rls): Eq. 28-38 are about LMS updates; set "
                       "controller.estimator to lms, nlms, eq38 or eq36")
    out["steps_mu_below_eta"] = int(np.sum(np.all(mu_u < eta[:, None], axis=1)))
    ratio_mu = mu_u / eta[:, None]
    gain_exact = np.abs(1.0 - ratio_mu)
    gain_paper = np.abs(1.0 - ratio_mu * yp)
    out["small_gain_delta"] = float(np.max(gain_exact)) if t_idx.size else None
    out["small_gain_delta_paper"] = float(np.max(gain_paper)) if t_idx.size else None
    out["bounds_held"] = {
        "eq28_mu_below_eta": _fraction(np.all(mu_u < eta[:, None], axis=1)),
        "eq36_mu_below_2eta": _fraction(np.all(mu_u < 2 * eta[:, None], axis=1)),
        "eq36_mu_yprime_below_2eta": _fraction(np.all(mu_u * yp < 2 * eta[:, None], axis=1)),
        "eq38_mu_below_2eta_yprime": _fraction(np.all(mu_u < 2 * eta[:, None] * yp, axis=1)),
    }
    out["mu_over_eta_median"] = float(np.median(ratio_mu)) if t_idx.size else None
    if true_theta is None:
        out.update(lossless_max_abs_deviation=None, contraction_violations=None,
                   energy_ratio_max=None, energy_ratio_max_mu_below_eta=None)
        if "note" not in out:
            out["note"] = ("the true parameters are unknown (the plant is not a U-model of "
                           "the controller's structure), so the lossless identity (Eq. "
                           "32), the energy ratios (Eq. 28) and the parameter error, which "
                           "need them, are not formed; the rate bounds above are")
        return out
    T = np.asarray(true_theta, float)
    before = T[None] - th[t_idx - 1]            # Theta~(t)   (before the update)
    after = T[None] - th[t_idx]                  # Theta~(t+1) (after it)
    e = result.measured[t_idx] - result.model_output[t_idx]
    e_a = np.einsum("kpn,kn->kp", before, phi)   # Eq. 19
    e_p = np.einsum("kpn,kn->kp", after, phi)    # Eq. 20
    v = e - e_a                                  # Eq. 23
    nb = np.sum(before ** 2, axis=2)             # per row ||Theta~_i(t)||^2
    na = np.sum(after ** 2, axis=2)
    with np.errstate(divide="ignore", invalid="ignore"):
        r28 = (na + mu_u * e_a ** 2) / (nb + mu_u * v ** 2)
        r32 = (na + eta[:, None] * e_a ** 2) / (nb + eta[:, None] * e_p ** 2)
    ok = np.isfinite(r32)
    dev = np.abs(r32[ok] - 1.0)
    below = mu_u < eta[:, None]
    viol = below & np.isfinite(r28) & (r28 > 1.0 + CONTRACTION_TOL)
    out["lossless_max_abs_deviation"] = float(np.max(dev)) if dev.size else None
    # no LMS-family update (rls): nothing was checked, which is not "no violation"
    out["contraction_violations"] = int(np.sum(np.any(viol, axis=1))) if t_idx.size else None
    out["energy_ratio_max"] = float(np.nanmax(r28)) if r28.size else None
    out["energy_ratio_max_mu_below_eta"] = (float(np.nanmax(r28[below]))
                                            if np.any(below) else None)
    out["parameter_error_initial"] = float(np.linalg.norm(T - th[0]))
    # the last recorded parameters (a controller that declared divergence left the loop,
    # and the rows after that are NaN)
    rows = np.flatnonzero(np.all(np.isfinite(th.reshape(len(th), -1)), axis=1))
    out["parameter_error_final"] = (float(np.linalg.norm(T - th[rows[-1]])) if rows.size
                                    else None)
    out["per_step"] = {"t": t_idx, "eq28": r28, "eq32": r32, "gain": gain_exact}
    return out
