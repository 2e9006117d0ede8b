"""Plants with dead time: the one-step inverse against the receding horizon and the PID.

    python benchmarks/dead_time.py [--seeds 3] [--json FILE]

The plants of ``benchmarks/dead_time_plants.py`` (cited there), each given as a user
gives a plant of their own, ``[plant] type = "python"``: a Hammerstein plant whose input
first moves the output after two more samples than the one-step inverse assumes, and
the Wood-Berry column, whose four paths have 1-7 minutes of dead time. Reachable-step
references, 30 dB output noise. Per plant and seed, ``max_i relative_rmse_i`` of

* ``default``: the default controller (no ``[controller]`` table): it hands over to the
  receding horizon when the one-step inverse fails (S4), with the input lags chosen from
  the run at that sample (S6, umodel/control/supervisor.py);
* ``limits, kept``: the default with ``supervisor_handover_unreachable = false`` and
  ``supervisor_handover_lags = 0``: the hand-over's window counts inputs on a limit only,
  and the model stays as configured;
* ``held off``: the default with ``supervisor_handover_held = false``: a pinned input
  resting inside the limits with the target out of reach does not count towards the
  hand-over (S4);
* ``pid``: the tuned PID baseline (``type = "pid"``);
* ``horizon``: ``horizon = 20``, ``move_weight = 0.01``, the default model;
* ``horizon + lags``: the same with ``input_lags`` covering the dead time (3 for the
  Hammerstein plant, 7 for the column), so that the plan predicts through the delay.

The runs take the compiled controller against the Python plant (``umodel.engine.run``).
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent

PLANTS = {
    "hammerstein-dead-time": dict(
        plant={"type": "python", "factory": "dead_time_plants:make_hammerstein_dead_time",
               "noise_snr_db": 30},
        steps=2000, hold=100, lags=3),
    "wood-berry": dict(
        plant={"type": "python", "factory": "dead_time_plants:make_wood_berry",
               "noise_snr_db": 30},
        steps=3000, hold=200, lags=7),
}

HORIZON = {"horizon": 20, "move_weight": 0.01}


#: the hand-over's window counting inputs on a limit only (S4), the model kept (no S6)
LIMITS_KEPT = {"supervisor_handover_unreachable": False, "supervisor_handover_lags": 0}


def controllers(lags: int) -> dict:
    return {"default": None, "limits, kept": dict(LIMITS_KEPT),
            "held off": {"supervisor_handover_held": False}, "pid": {"type": "pid"},
            "horizon": dict(HORIZON), "horizon + lags": {**HORIZON, "input_lags": lags}}


def one(name: str, seed: int, controller) -> dict:
    from umodel.config import parse_config
    from umodel.engine import run
    spec = PLANTS[name]
    data = {"steps": spec["steps"], "seed": seed, "plant": dict(spec["plant"]),
            "reference": {"type": "reachable-steps", "hold": spec["hold"]}}
    if controller is not None:
        data["controller"] = dict(controller)
    s = run(parse_config(data, base_dir=HERE), record_parameters=False).summary()
    rel = [v for v in s["relative_rmse"] if v is not None]
    return {"rel": float(max(rel)) if rel and not s["diverged"] else float("inf"),
            "handover_at": s.get("handover_at"), "saturated": s["u_saturated_fraction"]}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=3)
    ap.add_argument("--json", help="also write the rows to this JSON file")
    a = ap.parse_args(argv)
    rows = []
    for name, spec in PLANTS.items():
        for seed in range(a.seeds):
            row = {"plant": name, "seed": seed}
            for label, ctrl in controllers(spec["lags"]).items():
                t0 = time.perf_counter()
                r = one(name, seed, ctrl)
                row[label] = r["rel"]
                if label == "default":
                    row["handover_at"] = r["handover_at"]
                print(f"{name} seed {seed} {label}: {r['rel']:.3f} "
                      f"({time.perf_counter() - t0:.1f} s)", file=sys.stderr, flush=True)
            rows.append(row)
    labels = list(controllers(0))
    print("| plant | seed | " + " | ".join(labels) + " | default hands over at |")
    print("|---|---:|" + "---:|" * len(labels) + "---:|")
    for r in rows:
        cells = [f"{r[k]:.3f}" for k in labels]
        print(f"| {r['plant']} | {r['seed']} | " + " | ".join(cells)
              + f" | {r['handover_at'] if r['handover_at'] is not None else '-'} |")
    for name in PLANTS:
        med = {k: float(np.median([r[k] for r in rows if r["plant"] == name]))
               for k in labels}
        print(f"| {name} | median | " + " | ".join(f"{med[k]:.3f}" for k in labels)
              + " | |")
    if a.json:
        Path(a.json).write_text(json.dumps(rows, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
