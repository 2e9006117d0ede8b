"""The stability map of a sweep: tracking error and divergence over ``mu/eta`` and SNR.

Sections 4-5 of the paper bound the LMS learning rate by multiples of
``eta(t) = 1/||phi(t)||^2`` (Eq. 25): ``0 < mu < eta`` makes the update a contraction
(Eq. 28), and the small-gain argument of Eq. 33-36 gives l2 stability for
``0 < mu < 2 eta`` (Eq. 36 with the mean-value factor 1, ERRATA item 8). The map puts
the learning rate as a multiple of ``eta`` on the x axis (column ``mu_over_eta`` of the
table: exact for NLMS, the run's median for the other rules), the output SNR on the y axis
(noise-free runs in a top row), colours each cell by the relative RMSE (log scale; the
median over the runs of the cell, e.g. seeds, of the mean over outputs, diverged runs
left out) and marks cells with diverged runs by a cross (``k/n`` when only some
diverged). One panel per estimator; the two bounds are drawn as vertical lines.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from ..errors import ConfigError

__all__ = ["stability_map", "map_cells", "REQUIRED_COLUMNS"]

REQUIRED_COLUMNS = ("estimator", "learning_rate", "noise_snr_db", "mu_over_eta", "diverged")


def _floats(series) -> np.ndarray:
    return np.array([np.nan if v is None or (isinstance(v, float) and math.isnan(v))
                     else float(v) for v in series], float)


def map_cells(df, source: str = "table") -> list[dict]:
    """Aggregate a sweep table into map cells.

    One cell per (estimator, learning_rate, noise_snr_db), over the runs of the
    LMS-family estimators that finished without error. Each cell holds ``estimator``,
    ``x`` (median ``mu_over_eta``), ``snr`` (``inf`` for no noise), ``rel_rmse`` (median
    over the non-diverged runs of the mean relative RMSE over outputs; NaN if none),
    ``diverged`` and ``runs`` (counts).
    """
    missing = [c for c in REQUIRED_COLUMNS if c not in df.columns]
    rel_cols = sorted(c for c in df.columns if c.startswith("relative_rmse_"))
    if missing or not rel_cols:
        raise ConfigError(source, "not a sweep table (missing column "
                                  f"{(missing or ['relative_rmse_0'])[0]!r})")
    if "error" in df.columns:
        df = df[df["error"].isna()]
    x_all = _floats(df["mu_over_eta"])
    df = df[np.isfinite(x_all)]
    if len(df) == 0:
        raise ConfigError(source, "no run with a learning rate as a multiple of eta (the "
                                  "map needs lms, nlms, eq38 or eq36 runs that finished)")
    x = _floats(df["mu_over_eta"])
    snr = _floats(df["noise_snr_db"])
    snr[np.isnan(snr)] = np.inf
    lr = _floats(df["learning_rate"])
    rel = np.column_stack([_floats(df[c]) for c in rel_cols])
    counted = np.sum(np.isfinite(rel), axis=1)
    rel_mean = np.where(counted > 0, np.nansum(rel, axis=1) / np.maximum(counted, 1), np.nan)
    div = np.array([bool(v) for v in df["diverged"]])
    est = np.array([str(v) for v in df["estimator"]])
    cells = []
    keys = sorted(set(zip(est, lr, snr)))
    for e, l, s in keys:
        sel = (est == e) & (lr == l) & (snr == s)
        ok = sel & ~div & np.isfinite(rel_mean)
        cells.append({"estimator": e, "learning_rate": float(l), "x": float(np.median(x[sel])),
                      "snr": float(s),
                      "rel_rmse": float(np.median(rel_mean[ok])) if ok.any() else math.nan,
                      "diverged": int(np.sum(div[sel])), "runs": int(np.sum(sel))})
    return cells


#: the table's columns that are the map's own axes and panels
_MAPPED = ("controller.estimator", "controller.learning_rate", "plant.noise_snr_db",
           "estimator", "learning_rate", "noise_snr_db")


def _left_out_note(df, plotted: int) -> str:
    """What the map does not show: the runs left out (by estimator: RLS has no ``mu``;
    runs that raised) and the grid's other axes, pooled into each cell."""
    parts = []
    left = len(df) - plotted
    if left:
        raised = (df["error"].notna().to_numpy() if "error" in df.columns
                  else np.zeros(len(df), bool))
        errors = int(raised.sum())
        by = {}
        for e, x, r in zip(df["estimator"], _floats(df["mu_over_eta"]), raised):
            if not r and not np.isfinite(x):
                by[str(e)] = by.get(str(e), 0) + 1
        what = [f"{k} {e}" for e, k in sorted(by.items())]
        if errors:
            what.append(f"{errors} that raised")
        parts.append(f"{left} left out ({', '.join(what)}: no mu/eta to map)"
                     if not errors else f"{left} left out ({', '.join(what)})")
    pooled = []
    for c in df.columns:
        # the grid's paths (a top-level key such as steps is the column grid.steps; the
        # bare steps column is the summary's) and seed
        if c in _MAPPED or not ("." in c or c == "seed"):
            continue
        n = len({repr(v) for v in df[c]})
        if n > 1:
            pooled.append(f"{c} ({n} values)")
    if pooled:
        parts.append("pooled in each cell: " + ", ".join(pooled))
    return ("\n" + "; ".join(parts)) if parts else ""


def _edges(values: np.ndarray, log: bool) -> np.ndarray:
    v = np.sort(values)
    if log:
        lv = np.log(v)
        if len(v) == 1:
            return np.exp(np.array([lv[0] - 0.2, lv[0] + 0.2]))
        mid = 0.5 * (lv[1:] + lv[:-1])
        return np.exp(np.concatenate([[lv[0] - (mid[0] - lv[0])], mid,
                                      [lv[-1] + (lv[-1] - mid[-1])]]))
    if len(v) == 1:
        return np.array([v[0] - 5.0, v[0] + 5.0])
    mid = 0.5 * (v[1:] + v[:-1])
    return np.concatenate([[v[0] - (mid[0] - v[0])], mid, [v[-1] + (v[-1] - mid[-1])]])


_NAMES = {"nlms": "NLMS (mu = lr eta)", "lms": "LMS (constant mu)",
          "eq38": "Eq. 38 as printed", "eq36": "Eq. 36 rule"}


def stability_map(df, path: str | Path | None = None, title: str | None = None,
                  source: str = "table"):
    """Draw the stability map of a sweep table (a pandas DataFrame); returns the figure.

    Parameters
    ----------
    df : pandas.DataFrame
        A table written by ``umodel sweep``.
    path : path, optional
        Where to save (format from the extension).
    title : str, optional
    source : str
        Name of the table in error messages.
    """
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.collections import PatchCollection
    from matplotlib.colors import LogNorm
    from matplotlib.patches import Rectangle
    from matplotlib.ticker import FormatStrFormatter, NullFormatter

    cells = map_cells(df, source)
    estimators = sorted({c["estimator"] for c in cells},
                        key=lambda e: list(_NAMES).index(e) if e in _NAMES else 99)
    finite = np.array([c["rel_rmse"] for c in cells if np.isfinite(c["rel_rmse"])
                       and c["rel_rmse"] > 0])
    lo, hi = (finite.min(), finite.max()) if finite.size else (0.1, 1.0)
    if hi <= lo:
        lo, hi = lo / 2, hi * 2
    norm = LogNorm(lo, hi)
    cmap = plt.get_cmap("viridis").with_extremes(bad="0.35")

    snrs = np.array(sorted({c["snr"] for c in cells}))
    finite_snr = snrs[np.isfinite(snrs)]
    step = float(np.min(np.diff(finite_snr))) if finite_snr.size > 1 else 10.0
    top = (finite_snr.max() + step) if finite_snr.size else 0.0
    ypos = {s: (top if not np.isfinite(s) else s) for s in snrs}
    y_edges = _edges(np.array(sorted(ypos.values())), log=False)
    y_lo = dict(zip(sorted(ypos.values()), y_edges[:-1]))
    y_hi = dict(zip(sorted(ypos.values()), y_edges[1:]))

    n = len(estimators)
    fig, axes = plt.subplots(1, n, figsize=(5.2 * n + 1.2, 4.4), squeeze=False,
                             sharey=True, constrained_layout=True)
    axes = axes[0]
    xs_all = np.array([c["x"] for c in cells])
    x_min, x_max = xs_all.min(), xs_all.max()
    for ax, e in zip(axes, estimators):
        mine = [c for c in cells if c["estimator"] == e]
        patches, colours = [], []
        for s in snrs:
            row = sorted((c for c in mine if c["snr"] == s), key=lambda c: c["x"])
            if not row:
                continue
            xe = _edges(np.array([c["x"] for c in row]), log=True)
            for c, x0, x1 in zip(row, xe[:-1], xe[1:]):
                y0, y1 = y_lo[ypos[s]], y_hi[ypos[s]]
                patches.append(Rectangle((x0, y0), x1 - x0, y1 - y0))
                colours.append(c["rel_rmse"])
                x_min, x_max = min(x_min, x0), max(x_max, x1)
                if c["diverged"]:
                    xc, yc = math.sqrt(x0 * x1), 0.5 * (y0 + y1)
                    ax.plot([xc], [yc], marker="x", color="black" if np.isfinite(
                        c["rel_rmse"]) else "white", ms=11, mew=2.2, zorder=4)
                    if c["diverged"] < c["runs"]:
                        ax.annotate(f"{c['diverged']}/{c['runs']}", (xc, yc),
                                    xytext=(0, -13), textcoords="offset points",
                                    ha="center", fontsize=7, zorder=4)
        vals = np.array(colours, float)
        pc = PatchCollection(patches, cmap=cmap, norm=norm, edgecolor="white",
                             linewidth=0.6)
        pc.set_array(np.ma.masked_invalid(vals))
        ax.add_collection(pc)
        for xb, label, ls in ((1.0, "Eq. 28: mu = eta (contraction)", "--"),
                              (2.0, "Eq. 36: mu = 2 eta (small gain)", "-")):
            ax.axvline(xb, color="crimson", ls=ls, lw=1.8, zorder=5, label=label)
        ax.set_xscale("log")
        ax.set_title(_NAMES.get(e, e), fontsize=10)
        ax.set_xlabel("learning rate mu / eta" + (" (median over the run)"
                                                  if e != "nlms" else ""))
    # ticks on each panel's own rates when there are few (a rate grid, e.g. NLMS), with
    # the two bounds; else decades
    for ax, e in zip(axes, estimators):
        grid_x = sorted({float(f"{c['x']:.3g}") for c in cells
                         if c["estimator"] == e and np.isfinite(c["x"])})
        on_grid = len(grid_x) <= 10
        # the bounds get a tick of their own unless a rate's label would sit on it
        bounds = {b for b in (1.0, 2.0) if all(abs(math.log(x / b)) > 0.15 for x in grid_x)}
        ticks = sorted(set(grid_x) | bounds) if on_grid else [
            t for t in (0.01, 0.02, 0.05, 0.1, 0.2, 0.5, 1, 2, 5, 10, 20, 50, 100)
            if min(x_min, 0.9) <= t <= max(x_max, 2.2)]
        ax.set_xlim(min(x_min, 0.9), max(x_max, 2.2))
        ax.set_xticks(ticks)
        ax.xaxis.set_major_formatter(FormatStrFormatter("%.3g"))
        ax.xaxis.set_minor_formatter(NullFormatter())
        if on_grid:                       # close rates on a log axis: slanted labels
            ax.tick_params(axis="x", labelrotation=45, labelsize=8)
        ax.set_ylim(y_edges[0], y_edges[-1])
    axes[0].set_ylabel("output SNR (dB)")
    axes[0].set_yticks(sorted(ypos.values()))
    axes[0].set_yticklabels(["no noise" if not np.isfinite(s) else f"{s:g}" for s in
                             sorted(ypos, key=lambda s: ypos[s])])
    # the bounds' legend under the map, where it covers no cell
    handles, labels = axes[-1].get_legend_handles_labels()
    fig.legend(handles, labels, loc="outside lower center", ncol=2, fontsize=8,
               frameon=False)
    sm = plt.cm.ScalarMappable(norm=norm, cmap=cmap)
    cb = fig.colorbar(sm, ax=list(axes), shrink=0.95)
    if hi / lo < 30:  # less than about a decade and a half: label the minor ticks too
        cb.ax.yaxis.set_minor_formatter(FormatStrFormatter("%.3g"))
    cb.ax.yaxis.set_major_formatter(FormatStrFormatter("%.3g"))
    cb.set_label("relative RMSE (median of runs, mean of outputs)")
    runs = sum(c["runs"] for c in cells)
    div = sum(c["diverged"] for c in cells)
    fig.suptitle((title + "\n" if title else "") +
                 f"{runs} runs, {div} diverged (x; grey: every run of the cell diverged)"
                 + _left_out_note(df, runs), fontsize=10)
    if path is not None:
        fig.savefig(path, dpi=130)
    return fig
