"""Figures of the reproduction: the paper-style tracking plots (Figs. 5-10) and the arm's
workspace figure (target and tip paths in end-effector coordinates)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

__all__ = ["tracking_plot", "workspace_figure"]


def tracking_plot(result, title: str, path: str | Path, warmup: int = 0):
    """Reference (dashed) and output per output channel, inputs below, titled."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from ..analysis.figures import tracking_figure
    units = " (rad)" if "theta1" in (result.output_names or ()) else ""
    fig = tracking_figure(result, None, title=title, units=units, warmup=warmup)
    fig.savefig(path, dpi=110)
    plt.close(fig)


def workspace_figure(runs, path: str | Path):
    """One panel per arm run: reachable workspace, targets and the tip's path."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from ..plants.kinematics import forward
    if not runs:
        return
    n = len(runs)
    cols = min(3, n)
    rows = -(-n // cols)
    fig, axes = plt.subplots(rows, cols, figsize=(4.2 * cols, 4.0 * rows),
                             constrained_layout=True, squeeze=False)
    for ax in axes.flat[n:]:
        ax.set_visible(False)
    for ax, (exp, res, b) in zip(axes.flat, runs):
        g = b.plant.geometry
        # boundary of the workspace inside the joint limits: sample the joint box edges
        q1 = np.linspace(-g.q1_limit, g.q1_limit, 200)
        q2 = np.linspace(-g.q2_limit, g.q2_limit, 400)
        Q = np.array(np.meshgrid(q1, q2)).reshape(2, -1).T
        pts = forward(Q, g)
        ax.plot(pts[:, 0], pts[:, 1], ",", color="0.85", zorder=0)
        tip_r = forward(res.reference, g)
        tip_y = forward(res.output, g)
        ax.plot(tip_y[:, 0], tip_y[:, 1], color="C0", lw=0.9, label="tip path")
        ax.plot(tip_r[:, 0], tip_r[:, 1], "kx", ms=7, mew=1.5, label="targets")
        ax.plot([0], [0], "ks", ms=5)
        ax.set_aspect("equal")
        ax.set_xlim(-0.55, 0.55)
        ax.set_ylim(-0.55, 0.55)
        ax.set_xlabel("x (m)")
        ax.set_ylabel("y (m)")
        ax.set_title(f"{exp.key}: {exp.controller}, load {exp.load}", fontsize=9)
        ax.grid(alpha=0.3)
        ax.legend(loc="lower left", fontsize=7)
    fig.suptitle("Robot arm in end-effector coordinates: targets (x) and tip path; grey = "
                 "reachable inside the joint limits", fontsize=10)
    fig.savefig(path, dpi=110)
    plt.close(fig)
