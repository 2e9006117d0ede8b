"""Output noise at a given signal-to-noise ratio (docs/contract.md section 1, ERRATA item 3)."""

from __future__ import annotations

import numpy as np

__all__ = ["noise_std", "white_noise"]


def noise_std(reference: np.ndarray, snr_db: float) -> np.ndarray:
    """Per-output ``sigma_i = sqrt(mean_t r_i(t)^2 / 10^(S/10))``.

    Where ``r^2`` would overflow (a reference of size 1e200) the same number is computed
    as ``s_i sqrt(mean_t (r_i / s_i)^2) / 10^(S/20)`` with ``s_i = max_t |r_i|``, which
    stays finite.
    """
    r = np.asarray(reference, float)
    with np.errstate(over="ignore", invalid="ignore"):
        std = np.sqrt(np.mean(r ** 2, axis=0) / 10.0 ** (snr_db / 10.0))
    if np.all(np.isfinite(std)) or not np.all(np.isfinite(r)):
        return std
    scale = np.max(np.abs(r), axis=0)
    safe = np.where(scale > 0, scale, 1.0)
    rms = scale * np.sqrt(np.mean((r / safe) ** 2, axis=0))
    return rms / 10.0 ** (snr_db / 20.0)


def white_noise(reference: np.ndarray, snr_db: float | None,
                rng: np.random.Generator) -> np.ndarray:
    """White Gaussian ``v(t)`` with the standard deviation of :func:`noise_std`; zeros if no SNR."""
    r = np.asarray(reference, float)
    if snr_db is None:
        return np.zeros_like(r)
    return rng.standard_normal(r.shape) * noise_std(r, snr_db)[None, :]
