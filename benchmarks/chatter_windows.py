"""How much the one-step inverse's input moves on the benchmarks: the measurements behind
the chatter test (S5 of umodel/control/supervisor.py, ``supervisor_handover_chatter``).

    python benchmarks/chatter_windows.py [--set literature|heat-exchanger] [--seeds 3]

Each run is the default controller with S5 off (``supervisor_handover_chatter = 0``)
and S4 counting inputs on a limit only (``supervisor_handover_unreachable = false``, so
that the one-step inverse runs until its input sits on limits; the model kept,
``supervisor_handover_lags = 0``), on the protocol of ``benchmarks/literature.py`` or of
``benchmarks/heat_exchanger_seeds.py``. Per run it prints the largest mean, over windows
of ``handover_window`` (100) consecutive closed-loop samples before any hand-over (S4)
and without an excitation, of ``max_k |U_k(t) - U_k(t-1)| / (u_max,k - u_min,k)``, and
the run's relative RMSE. S5 hands over where the watch's window mean exceeds
``handover_chatter`` (0.35).
"""

from __future__ import annotations

import argparse
import copy
import sys
from dataclasses import replace
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

import umodel.control.supervisor as supervisor  # noqa: E402

W = supervisor.SupervisorOptions().handover_window


def largest_window_move(res, u_min, u_max) -> float:
    """The largest mean input move (a fraction of the range) over ``W`` closed-loop
    samples before the hand-over."""
    U = res.inputs
    ex = res.flags["exciting"] | res.flags.get("reexciting", np.zeros(len(U), bool))
    end = res.info.get("handover_at") or len(U)
    move = supervisor.input_move(U[1:end], U[:end - 1], u_min, u_max)       # S5's move
    ok = ~(ex[1:end] | ex[:end - 1])
    best = 0.0
    for s in range(0, len(move) - W + 1):
        if ok[s:s + W].all():
            best = max(best, float(move[s:s + W].mean()))
    return best


def without_s5(ctrl):
    """The fresh controller ``ctrl`` with the chatter hand-over (S5) off, S4 on limits
    only and the model kept at a hand-over (the module doc)."""
    ctrl.config = replace(ctrl.config, supervisor=replace(
        ctrl.config.supervisor, handover_chatter=0.0, handover_unreachable=False,
        handover_lags=0))
    ctrl.reset()
    return ctrl


def rel(res) -> float:
    return max(v for v in res.summary()["relative_rmse"] if v is not None)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--set", default="literature", choices=("literature", "heat-exchanger"))
    ap.add_argument("--seeds", type=int, default=None,
                    help="seeds per plant (literature: 3; heat exchanger: 20)")
    a = ap.parse_args(argv)
    from umodel.engine import simulate
    print(f"# largest mean input move over {W} closed-loop samples (S5 off)\n")
    print("| plant | seed | largest window mean move | max rel. RMSE | handover at (S4) |")
    print("|---|---:|---:|---:|---:|")
    if a.set == "literature":
        import literature as L
        from literature_plants import make_plant
        for case in [c for c in L.SETUP if not c.startswith("rh")] + ["rh5000-23"]:
            setup = L.SETUP[case]
            for seed in range(a.seeds or 3):
                plant = make_plant(setup["plant"])
                ref, inputs = L.reference_for(plant, setup, seed)
                noise = L.noise_for(ref, setup["steps"], seed)
                ctrl = without_s5(L.make_controller(plant, "default", setup, ref, inputs,
                                                    seed))
                res = simulate(plant, ctrl, ref, noise, setup["steps"], warmup=setup["hold"],
                               record_parameters=False)
                print(f"| {case} | {seed} | {largest_window_move(res, plant.u_min, plant.u_max):.3f}"
                      f" | {rel(res):.3f} | {res.info.get('handover_at') or '-'} |", flush=True)
    else:
        from heat_exchanger_seeds import BASE

        from umodel.config import parse_config
        from umodel.config.run import build
        for seed in range(a.seeds or 20):
            data = copy.deepcopy(BASE)
            data["seed"] = seed
            cfg = parse_config(data)
            b = build(cfg)
            res = simulate(b.plant, without_s5(b.controller), b.reference, b.noise, cfg.steps,
                           b.warmup, False)
            print(f"| heat-exchanger | {seed} | "
                  f"{largest_window_move(res, b.plant.u_min, b.plant.u_max):.3f} | "
                  f"{rel(res):.3f} | {res.info.get('handover_at') or '-'} |", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
