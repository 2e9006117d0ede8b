"""Tracking metrics of a run (docs/contract.md section 2)."""

from __future__ import annotations

import numpy as np

__all__ = ["tracking_metrics"]


def _list(a):
    return [None if not np.isfinite(v) else float(v) for v in np.atleast_1d(a)]


def tracking_metrics(reference: np.ndarray, output: np.ndarray, inputs: np.ndarray,
                     u_min: np.ndarray, u_max: np.ndarray, warmup: int,
                     dt: float = 1.0) -> dict:
    """Metrics over ``t >= warmup`` of ``r(t) - y°(t)`` (``y°``: the noise-free output).

    Returns a dict with ``rmse``, ``relative_rmse`` (``rmse / std(r)``, ``None`` where the
    std is 0), ``iae``, ``ise`` (sums times ``dt``), ``max_abs_error`` (lists, one per
    output) and ``u_saturated_fraction``. Non-finite values become ``None``.
    """
    r = np.asarray(reference, float)[warmup:]
    y = np.asarray(output, float)[warmup:]
    u = np.asarray(inputs, float)[warmup:]
    err = r - y
    n = len(err)
    if n == 0:
        nothing = [None] * r.shape[1]
        return {"rmse": nothing, "relative_rmse": nothing, "iae": nothing, "ise": nothing,
                "max_abs_error": nothing, "u_saturated_fraction": None}
    with np.errstate(invalid="ignore", over="ignore"):
        rmse = np.sqrt(np.mean(err ** 2, axis=0))
        std = np.std(r, axis=0)
        rel = np.where(std > 1e-12 * (1 + np.abs(np.mean(r, axis=0))), rmse / np.where(
            std > 0, std, 1.0), np.nan)
        iae = np.sum(np.abs(err), axis=0) * dt
        ise = np.sum(err ** 2, axis=0) * dt
        mae = np.max(np.abs(err), axis=0)
    tol = 1e-9 * (u_max - u_min)
    sat = np.any((u <= u_min + tol) | (u >= u_max - tol), axis=1)
    return {"rmse": _list(rmse), "relative_rmse": _list(rel), "iae": _list(iae),
            "ise": _list(ise), "max_abs_error": _list(mae),
            "u_saturated_fraction": float(np.mean(sat))}
