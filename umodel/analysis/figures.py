"""Figures in the style of the paper's Figs. 5-10: reference and output per channel, and
the input below."""

from __future__ import annotations

from pathlib import Path

import numpy as np

__all__ = ["tracking_figure"]


def tracking_figure(result, path: str | Path | None = None, title: str | None = None,
                    units: str = "", warmup: int = 0):
    """Plot reference and noise-free output per output channel, and the inputs.

    Parameters
    ----------
    result : SimulationResult
    path : path, optional
        Where to save (format from the extension); the figure is returned either way.
    title : str, optional
        Figure title (plant, controller, load...).
    units : str
        Appended to the output axes' labels.
    warmup : int
        First sample of the metrics, marked on every axis (0: no mark).
    """
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    p, m = result.output.shape[1], result.inputs.shape[1]
    n_in = m if _inputs_apart(result.inputs) else 1
    fig, axes = plt.subplots(p + n_in, 1, figsize=(9, 2.1 * (p + n_in) + 0.6), sharex=True,
                             constrained_layout=True, squeeze=False)
    axes = axes[:, 0]
    t = result.time
    xlabel = "time (s)" if result.dt != 1.0 else "sample"
    for i in range(p):
        ax = axes[i]
        name = result.output_names[i] if result.output_names else f"y{i + 1}"
        # the reference drawn over the output, so that it shows where tracking is good
        ax.plot(t, result.reference[:, i], "k--", lw=1.0, label="reference", zorder=3)
        ax.plot(t, result.output[:, i], color="C0", lw=1.1, label="output (noise-free)")
        ax.set_ylabel(f"{name}{units}")
        ax.grid(alpha=0.3)
        ax.legend(loc="upper right", fontsize=8, ncol=2)
    in_axes = axes[p:]
    for j in range(m):
        name = result.input_names[j] if result.input_names else f"u{j + 1}"
        in_axes[j % n_in].plot(t, result.inputs[:, j], lw=0.9, label=name,
                               color=f"C{j}")
    exc = result.flags.get("exciting")
    if exc is not None and np.any(exc):
        # each run of excited samples: the first, from sample 0, is the start-up; the
        # later ones are the supervisor's re-excitations (S3)
        on = np.asarray(exc, bool)
        edges = np.flatnonzero(np.diff(np.concatenate([[0], on.astype(np.int8), [0]])))
        labelled = set()                 # each kind of span is labelled once
        for i0, i1 in zip(edges[::2], edges[1::2]):
            startup = i0 == 0
            lo, hi = t[i0], t[min(i1, len(t) - 1)]
            for a in axes:
                a.axvspan(lo, hi, color="0.85" if startup else "#f3e0c0", lw=0, zorder=0)
            if startup not in labelled:
                labelled.add(startup)
                axes[0].annotate(" start-up excitation" if startup else " re-excitation",
                                 (lo, 0.96 if startup else 0.88),
                                 xycoords=("data", "axes fraction"), fontsize=7,
                                 color="0.4", va="top")
    if 0 < warmup < len(t):
        for a in axes:
            a.axvline(t[warmup], color="0.5", lw=0.8, ls=":")
        axes[0].annotate(" metrics from here", (t[warmup], 0.04),
                         xycoords=("data", "axes fraction"), fontsize=7, color="0.4",
                         va="bottom")
    da = result.diverged_at
    if result.diverged and da is not None and da < len(t):
        # the controller declared divergence here and left the loop (the input held)
        for a in axes:
            a.axvline(t[da], color="C3", lw=1.0)
        axes[0].annotate(" controller diverged: input held" if da + 1 < len(t)
                         else " diverged", (t[da], 0.86),
                         xycoords=("data", "axes fraction"), fontsize=7, color="C3",
                         va="top")
    for j, ax in enumerate(in_axes):
        name = result.input_names[j] if result.input_names else f"u{j + 1}"
        ax.set_ylabel("input" if n_in == 1 else name)
        ax.grid(alpha=0.3)
        ax.legend(loc="upper right", fontsize=8, ncol=max(1, m // n_in))
    axes[-1].set_xlabel(xlabel)
    if title:
        fig.suptitle(title)
    if path is not None:
        fig.savefig(path, dpi=110)
        plt.close(fig)
    return fig


def _inputs_apart(inputs) -> bool:
    """Whether the inputs need an axis each: their ranges together span more than three
    times the widest of them (a feed flow of 80-110 beside a coolant temperature of
    285-300 would each look flat on a shared axis)."""
    u = np.asarray(inputs, float)
    if u.shape[1] < 2 or not np.all(np.isfinite(u)):
        return False
    lo, hi = u.min(axis=0), u.max(axis=0)
    widest = float(np.max(hi - lo))
    return float(hi.max() - lo.min()) > 3.0 * max(widest, 1e-12)
