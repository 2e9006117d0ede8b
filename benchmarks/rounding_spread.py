"""How far a run moves when its noise changes in the 13th digit: the spread of a figure
of benchmarks/literature.py that rounding alone can cause.

    python benchmarks/rounding_spread.py --plants vdv-cstr,quad-tank-nmp \\
        --controllers default,horizon --engine auto

Each run is the row of ``benchmarks/literature.py`` (plant, seed, controller, engine),
again with its measurement noise multiplied by ``1 + eps`` for each ``eps`` of
``--eps``: a change far below the noise itself, of the size of the rounding differences
between two summation orders. A closed loop that amplifies rounding (an identified model
near the edge of what the plan or the inverse can use) shows a spread of its figure;
one that does not shows the same figure on every line. ``STUCK``: as in
benchmarks/literature.py, the run ends on a limit with the error above 0.1 of the
reference range.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

from literature import (SETUP, make_controller, make_plant, noise_for,  # noqa: E402
                        reference_for, stuck_at_end)


def run(case, name, seed, engine, eps):
    from umodel.engine import simulate
    setup = SETUP[case]
    plant = make_plant(setup["plant"])
    reference, inputs = reference_for(plant, setup, seed)
    steps = setup["steps"]
    noise = noise_for(reference, steps, seed) * (1.0 + eps)
    ctrl = make_controller(plant, name, setup, reference, inputs, seed, None)
    res = simulate(plant, ctrl, reference, noise, steps, warmup=setup["hold"],
                   record_parameters=False, engine=engine)
    rel = [v for v in res.summary()["relative_rmse"] if v is not None]
    return max(rel), stuck_at_end(res, plant)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--plants", default="vdv-cstr,quad-tank-nmp")
    ap.add_argument("--controllers", default="default")
    ap.add_argument("--engine", default="auto", choices=("auto", "python"))
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--eps", default="0,1e-13,-1e-13,2e-13",
                    help="relative changes of the noise, comma-separated")
    a = ap.parse_args(argv)
    eps = [float(x) for x in a.eps.split(",")]
    print(f"| run | engine | seed | {' | '.join(f'eps {e:g}' for e in eps)} | spread |")
    print("|---|---|---:|" + "---:|" * (len(eps) + 1))
    for case in a.plants.split(","):
        for name in a.controllers.split(","):
            runs = [run(case, name, a.seed, a.engine, e) for e in eps]
            vals = [v for v, _ in runs]
            print(f"| {case} {name} | {a.engine} | {a.seed} | "
                  + " | ".join(f"{v:.3f}" + (" STUCK" if stuck else "") for v, stuck in runs)
                  + f" | {max(vals) - min(vals):.3f} |", flush=True)


if __name__ == "__main__":
    main()
