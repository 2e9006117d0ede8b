"""How the arm's results depend on the sample time (the paper does not state it).

``python -m umodel.experiments.sample_time`` runs the PID (tuned at no load, at each
``dt``), the paper's U-model and the project's default U-model on the arm, with and
without load, at ``dt`` = 0.01, 0.05 and 0.1 s (10 targets of 4 s, seed 1), and prints
one line per run. The 100 Hz runs of the paper's controller are slow (minutes): its
inverse is unreachable at almost every sample, and Newton tries every restart.
"""

from __future__ import annotations

import numpy as np

from .section6 import PAPER_ARM, Experiment, _arm, run_experiment, step_metrics

__all__ = ["sample_time_sweep"]

#: (dt, RK4 substeps) of the sweep
SAMPLE_TIMES = ((0.01, 2), (0.05, 4), (0.1, 8))


def sample_time_sweep(targets: int = 10, sample_times=SAMPLE_TIMES, echo=print) -> list:
    """Run the sweep; returns one dict per run (and echoes a line for each)."""
    rows = []
    for dt, sub in sample_times:
        hold = int(round(4.0 / dt))
        for load in ("none", "strings"):
            for name, ctl in (("PID", {"type": "pid"}), ("paper", PAPER_ARM),
                              ("default", None)):
                cfg = _arm(load, ctl, targets * hold)
                cfg["plant"].update(dt=dt, substeps=sub)
                cfg["metrics"]["warmup"] = 2 * hold
                res, b = run_experiment(Experiment("sweep", "sweep", name, cfg))
                sm = step_metrics(res.reference, res.output, res.dt, b.warmup)
                row = {"dt": dt, "load": load, "controller": name,
                       "rmse": res.metrics["rmse"], "iae": res.metrics["iae"],
                       "steady_state_error": sm["steady_state_error"],
                       "u_saturated_fraction": res.metrics["u_saturated_fraction"]}
                rows.append(row)
                if echo:
                    echo(f"dt={dt:<5} load={load:8s} {name:8s} "
                         f"rmse={np.round(row['rmse'], 3)} iae={np.round(row['iae'], 2)} "
                         f"sse={np.round(row['steady_state_error'], 3)} "
                         f"sat={row['u_saturated_fraction']:.2f}")
    return rows


if __name__ == "__main__":  # pragma: no cover
    sample_time_sweep()
