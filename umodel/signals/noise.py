"""Output noise at a given signal-to-noise ratio (docs/contract.md section 1, ERRATA item 3)."""

from __future__ import annotations

import numpy as np

__all__ = ["noise_std", "white_noise"]


def noise_std(reference: np.ndarray, snr_db: float) -> np.ndarray:
    """Per-output ``sigma_i = sqrt(mean_t r_i(t)^2 / 10^(S/10))``."""
    r = np.asarray(reference, float)
    return np.sqrt(np.mean(r ** 2, axis=0) / 10.0 ** (snr_db / 10.0))


def white_noise(reference: np.ndarray, snr_db: float | None,
                rng: np.random.Generator) -> np.ndarray:
    """White Gaussian ``v(t)`` with the standard deviation of :func:`noise_std`; zeros if no SNR."""
    r = np.asarray(reference, float)
    if snr_db is None:
        return np.zeros_like(r)
    return rng.standard_normal(r.shape) * noise_std(r, snr_db)[None, :]
