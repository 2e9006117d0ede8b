"""Reference signals ``r(t)``, the set point for ``y(t)`` (docs/contract.md section 1).

Each generator returns an array of shape ``(n, p)``.
"""

from __future__ import annotations

import numpy as np

from ..errors import DimensionError, UnreachableError
from ..plants.base import Plant

__all__ = ["steps", "random_steps", "reachable_steps", "hold_levels", "sine", "multisine",
           "from_table"]


def hold_levels(levels: np.ndarray, hold: int, n: int) -> np.ndarray:
    """Each row of ``levels`` held ``hold`` samples, cycled to length ``n``."""
    levels = np.atleast_2d(np.asarray(levels, float))
    idx = (np.arange(n) // hold) % len(levels)
    return levels[idx]


def steps(levels, hold: int, n: int) -> np.ndarray:
    """Explicit levels, each held ``hold`` samples, repeated cyclically: ``r`` of shape
    ``(n, p)``.

    ``levels`` is a list of levels, each a list of ``p`` numbers (``[[1.0, 0.8], [2.0,
    1.7]]``), or, for one output, a list of numbers, one level each (``[0.3, 0.6]``), as
    ``levels`` reads in a run file.
    """
    levels = np.asarray(levels, float)
    if levels.ndim == 1:
        levels = levels[:, None]
    return hold_levels(levels, hold, n)


def random_steps(low, high, hold: int, n: int, rng: np.random.Generator) -> np.ndarray:
    """Levels drawn uniformly in ``[low, high]`` per output, a new one every ``hold``."""
    low, high = np.asarray(low, float), np.asarray(high, float)
    k = -(-n // hold)
    return hold_levels(rng.uniform(low, high, size=(k, low.size)), hold, n)


def reachable_steps(plant: Plant, hold: int, n: int, rng: np.random.Generator,
                    margin: float = 0.1) -> np.ndarray:
    """Levels that some input inside the limits holds at steady state (ERRATA item 11).

    A constant input is drawn uniformly inside the limits (shrunk by ``margin`` of the
    range at each end) for each hold, and its steady-state output is the level.

    Raises
    ------
    UnreachableError
        The plant has no steady state to draw levels from (its ``reachable_levels``
        failed).
    """
    k = -(-n // hold)
    try:
        levels = plant.reachable_levels(rng, k, margin)
    except DimensionError:
        raise                                     # the plant breaks its protocol: say so
    except Exception as exc:  # noqa: BLE001 - any plant failure means: no steady state
        raise UnreachableError(f"'reachable-steps' needs a plant with a steady state: "
                               f"{exc}") from exc
    return hold_levels(levels, hold, n)


def sine(offset, amplitude, period: float, n: int, phase=0.0) -> np.ndarray:
    """``r_i(t) = offset_i + amplitude_i sin(2 pi t / period + phase_i)``, ``t = 0..n-1``.

    ``period`` is in samples; ``offset``, ``amplitude`` and ``phase`` (radians) are one
    value per output, or one for all.
    """
    offset, amplitude = np.atleast_1d(np.asarray(offset, float)), np.atleast_1d(
        np.asarray(amplitude, float))
    phase = np.atleast_1d(np.asarray(phase, float))
    t = np.arange(n)[:, None]
    return offset + amplitude * np.sin(2 * np.pi * t / float(period) + phase)


def multisine(offset, amplitude, periods, n: int) -> np.ndarray:
    """A sum of sines of the given ``periods`` (samples) per output, peak ``amplitude``.

    Schroeder's phases ``phi_k = -pi k (k - 1) / K`` keep the crest factor low
    (Schroeder, IEEE Trans. Inf. Theory 16, 1970); output ``i`` is shifted by
    ``2 pi i k / (K p)`` so the outputs are not copies of each other. Each output is
    scaled so that its largest deviation from ``offset`` over the ``n`` samples is
    ``amplitude``.
    """
    offset = np.atleast_1d(np.asarray(offset, float))
    amplitude = np.atleast_1d(np.asarray(amplitude, float))
    periods = np.asarray(periods, float).ravel()
    p = max(offset.size, amplitude.size)
    K = periods.size
    k = np.arange(1, K + 1)
    t = np.arange(n)[:, None, None]
    phase = -np.pi * k * (k - 1) / K + 2 * np.pi * np.arange(p)[:, None] * k / (K * p)
    s = np.sin(2 * np.pi * t / periods[None, None, :] + phase[None, :, :]).sum(axis=2)
    peak = np.max(np.abs(s), axis=0)
    return offset + amplitude * s / np.where(peak > 0, peak, 1.0)


def from_table(columns: dict, n: int, dt: float, names=(), p: int | None = None,
               interpolation: str = "hold") -> np.ndarray:
    """A reference from recorded columns (a CSV or Parquet file read into a dict).

    Parameters
    ----------
    columns : dict of name -> 1-D array
        One column per output in order, or columns named as the outputs (``names``);
        an optional column ``"t"`` (seconds) is resampled to ``t = k dt``.
    n : int
        Samples wanted; past the last row the last value is held.
    interpolation : ``"hold"`` or ``"linear"``
        With a time column: the last value given at or before each sample time (a
        set-point schedule), or linear interpolation between rows.

    Raises
    ------
    DimensionError
        Naming what does not fit (the configuration layer puts the key in front).
    """
    cols = {str(k): np.asarray(v, float) for k, v in columns.items()}
    t = cols.pop("t", None)
    if names and all(nm in cols for nm in names):
        data = np.column_stack([cols[nm] for nm in names])
    elif p is None or len(cols) == p:
        data = np.column_stack(list(cols.values())) if cols else np.zeros((0, 0))
    else:
        raise DimensionError(f"expected {p} reference columns (one per output"
                                  + (f", or columns named {', '.join(names)}" if names else "")
                                  + f") besides an optional 't', got {len(cols)}: "
                                  + ", ".join(cols))
    if data.shape[0] == 0:
        raise DimensionError("the file has no rows")
    if not np.all(np.isfinite(data)):
        row = int(np.flatnonzero(~np.all(np.isfinite(data), axis=1))[0])
        raise DimensionError(f"row {row + 1} of the data holds a value that is not a "
                                  f"finite number")
    if t is None:
        out = data[:n]
    else:
        if not np.all(np.isfinite(t)) or np.any(np.diff(t) <= 0):
            raise DimensionError("column 't' must be finite and strictly increasing")
        ts = np.arange(n) * float(dt)
        if interpolation == "linear":
            out = np.column_stack([np.interp(ts, t, data[:, i]) for i in range(data.shape[1])])
        else:
            idx = np.clip(np.searchsorted(t, ts + 1e-9 * float(dt), side="right") - 1, 0,
                          len(t) - 1)
            out = data[idx]
    if len(out) < n:
        out = np.vstack([out, np.repeat(out[-1:], n - len(out), axis=0)])
    return out
