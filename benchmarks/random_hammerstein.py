"""The default controller on random Hammerstein plants it was never tuned on.

    python benchmarks/random_hammerstein.py [--plants 30] [--offset 5000] [--workers 2]

Each plant (SISO, 2x2 or 3x3 in turn) draws: input polynomials of degree 2-4 (linear term
of magnitude 0.5-2, higher terms up to 0.6), one or two output lags, one or two input taps
``b``, limits [-1, 1] or [0, 2]; unstable draws are skipped. The run: reachable steps held
``--hold`` samples (300), ``--snr`` dB of noise (20, or ``none``), ``--steps`` (3000), the
default controller (no [controller] table) unless ``--controller`` gives one. The runs
take the compiled engine where it covers them (``umodel.engine.run``), the same numbers
as the Python reference's; with the supervisor on, a column counts its interventions.

Each row also says whether the plant's linear block is minimum phase: the transmission
zeros of ``B0 + B1 z^-1`` are the eigenvalues of ``-B0^-1 B1``. A one-step inverse such as
the U-model's (Eq. 7) cannot control a plant with a zero outside the unit circle.
"""

from __future__ import annotations

import argparse
import copy
import json
import time
from concurrent.futures import ProcessPoolExecutor

import numpy as np


def random_plant(index: int, offset: int) -> dict | None:
    g = np.random.default_rng(offset + index)
    p = (1, 2, 3)[index % 3]
    K = int(g.integers(2, 5))
    poly = np.zeros((p, K + 1))
    for i in range(p):
        poly[i, 1] = g.uniform(0.5, 2) * g.choice([-1, 1])
        poly[i, 2:] = g.uniform(-0.6, 0.6, K - 1)
    na = int(g.integers(1, 3))
    a = [np.diag(g.uniform(-0.5, 0.7, p)) / na + 0.1 * g.standard_normal((p, p)) / na
         for _ in range(na)]
    nb = int(g.integers(1, 3))
    b = [g.standard_normal((p, p)) + 2 * np.eye(p) * g.choice([-1, 1], p)]
    if nb == 2:
        b.append(0.4 * g.standard_normal((p, p)))
    lo = -1.0 if g.random() < 0.5 else 0.0
    return {"type": "hammerstein", "poly": poly.tolist(), "a": [x.tolist() for x in a],
            "b": [x.tolist() for x in b], "u_min": [lo] * p, "u_max": [lo + 2.0] * p,
            "noise_snr_db": 20}


def minimum_phase(plant: dict) -> bool:
    b = [np.array(x) for x in plant["b"]]
    if len(b) < 2:
        return True
    return bool(np.max(np.abs(np.linalg.eigvals(-np.linalg.solve(b[0], b[1])))) < 1.0)


def one(args):
    index, offset, steps, controller, hold, snr = args
    from umodel.config import parse_config
    from umodel.engine import run
    from umodel.errors import ConfigError
    plant = random_plant(index, offset)
    data = {"steps": steps, "seed": 0, "plant": plant,
            "reference": {"type": "reachable-steps", "hold": hold}}
    if snr is None:
        del plant["noise_snr_db"]
    else:
        plant["noise_snr_db"] = snr
    if controller:
        data["controller"] = dict(controller)
    try:
        cfg = parse_config(copy.deepcopy(data))
    except ConfigError:
        return index, plant, None          # unstable draw: skipped
    return index, plant, run(cfg, record_parameters=False).summary()


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--plants", type=int, default=30)
    ap.add_argument("--offset", type=int, default=5000)
    ap.add_argument("--steps", type=int, default=3000)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--hold", type=int, default=300)
    ap.add_argument("--snr", default="20", help="output SNR in dB, or 'none'")
    ap.add_argument("--controller", default="",
                    help='a [controller] table as JSON, e.g. \'{"probe_after": 0}\'')
    a = ap.parse_args(argv)
    controller = json.loads(a.controller) if a.controller else None
    snr = None if a.snr.lower() == "none" else float(a.snr)
    t0 = time.perf_counter()
    with ProcessPoolExecutor(a.workers) as ex:
        rows = list(ex.map(one, [(i, a.offset, a.steps, controller, a.hold, snr)
                                  for i in range(a.plants)]))
    print(f"# default controller on random Hammerstein plants (offset {a.offset}, "
          f"{time.perf_counter() - t0:.0f} s)\n")
    sup = any(s is not None and "reexcitations" in s for _, _, s in rows)
    print("| plant | size | poly degree | lags a/b | minimum phase | max rel. RMSE | diverged |"
          + (" reexcitations | handover at |" if sup else ""))
    print("|---:|:---:|:---:|:---:|:---:|---:|:---:|" + ("---:|---:|" if sup else ""))
    mp_worst, nmp = [], []
    for i, plant, s in rows:
        if s is None:
            continue
        p = len(plant["u_min"])
        mp = minimum_phase(plant)
        worst = max(v for v in s["relative_rmse"] if v is not None)
        (mp_worst if mp else nmp).append(worst)
        print(f"| {i} | {p}x{p} | {len(plant['poly'][0]) - 1} | {len(plant['a'])}/"
              f"{len(plant['b'])} | {'yes' if mp else 'no'} | {worst:.3f} | "
              f"{'yes' if s['diverged'] else 'no'} |"
              + (f" {s['reexcitations']} | {s.get('handover_at', '-')} |" if sup else ""))
    if mp_worst:
        print(f"\nminimum-phase plants: {len(mp_worst)}, max rel. RMSE {max(mp_worst):.3f}, "
              f"median {np.median(mp_worst):.3f}, above 0.25: "
              f"{sum(w > 0.25 for w in mp_worst)}")
    if nmp:
        print(f"non-minimum-phase plants: {len(nmp)}, rel. RMSE {np.round(nmp, 3).tolist()}")


if __name__ == "__main__":
    main()
