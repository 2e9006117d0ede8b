"""Do the compiled and the reference engines agree on divergence at the stability edge?

    python benchmarks/engines_agree.py                    # 10 seeds x 20,000 samples
    python benchmarks/engines_agree.py --seeds 3 --steps 2000 --json

NLMS on the noisy heat exchanger at ``mu/eta = 1.0`` (the edge of the bound
``0 < mu/eta < 2`` of Eq. 36 with ``y' = 1``) amplifies a last-bit difference at every
sample, so two engines that round differently anywhere would trip at different samples, or
one would trip and not the other. Each run is made by both engines
(``umodel.config.run_config`` and ``umodel.engine.run(cfg, "fast")``); the table gives
the sample each tripped at and the first sample where their outputs, inputs or
parameters differ in any bit (``-``: none).
"""

from __future__ import annotations

import argparse
import json
import sys
import time

import numpy as np


def _first_difference(a, b):
    n = min(len(a), len(b))
    a, b = a[:n].reshape(n, -1), b[:n].reshape(n, -1)
    same = np.all((a == b) | (np.isnan(a) & np.isnan(b)), axis=1)
    return None if same.all() else int(np.argmin(same))


def compare(seed, steps, learning_rate, estimator="nlms"):
    """Both engines on one heat-exchanger run; a dict of what they did."""
    from umodel import engine
    from umodel.config import parse_config, run_config

    cfg = parse_config({
        "steps": steps, "seed": seed,
        "plant": {"type": "heat-exchanger", "noise_snr_db": 20},
        "reference": {"type": "reachable-steps", "hold": 300},
        # the estimator at its stability edge, in a loop that does not track; both
        # engines run the one-step inverse (an NLMS or LMS loop never hands over to the
        # receding horizon, S4, and with --estimator rls the hand-over, which the compiled
        # engine does not cover, is turned off)
        "controller": {"type": "umodel-imc", "estimator": estimator,
                       "learning_rate": learning_rate, "supervisor_handover": 0}})
    ref = run_config(cfg, record_parameters=True)
    fast = engine.run(cfg, "fast", True)
    firsts = [_first_difference(getattr(ref, k), getattr(fast, k))
              for k in ("output", "inputs", "parameters")]
    firsts = [f for f in firsts if f is not None]
    if len(ref.output) != len(fast.output):
        firsts.append(min(len(ref.output), len(fast.output)))
    return {"seed": seed, "python_diverged_at": ref.diverged_at,
            "fast_diverged_at": fast.diverged_at,
            "agree": ref.diverged == fast.diverged and ref.diverged_at == fast.diverged_at,
            "first_difference": min(firsts) if firsts else None}


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[1],
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--seeds", type=int, default=10, help="seeds 0..N-1 (default 10)")
    ap.add_argument("--steps", type=int, default=20000, help="samples per run (20000)")
    ap.add_argument("--learning-rate", type=float, default=1.0, help="mu/eta (1.0)")
    ap.add_argument("--estimator", default="nlms", help="the estimator (nlms)")
    ap.add_argument("--json", action="store_true", help="print JSON instead of a table")
    a = ap.parse_args(argv)
    rows = []
    t0 = time.perf_counter()
    for seed in range(a.seeds):
        rows.append(compare(seed, a.steps, a.learning_rate, a.estimator))
        print(f"seed {seed} done ({time.perf_counter() - t0:.0f} s)", file=sys.stderr,
              flush=True)
    out = {"runs": rows, "disagree": sum(not r["agree"] for r in rows),
           "identical": sum(r["first_difference"] is None for r in rows),
           "diverged": sum(r["python_diverged_at"] is not None for r in rows)}
    if a.json:
        print(json.dumps(out, indent=1))
        return 0
    show = lambda v: "-" if v is None else str(v)
    print("| seed | python: diverged at | fast: diverged at | first differing sample |")
    print("|---|---|---|---|")
    for r in rows:
        print(f"| {r['seed']} | {show(r['python_diverged_at'])} | "
              f"{show(r['fast_diverged_at'])} | {show(r['first_difference'])} |")
    print(f"\n{out['disagree']} of {len(rows)} runs disagree on divergence; "
          f"{out['identical']} identical in every bit; {out['diverged']} diverged")
    return 0


if __name__ == "__main__":
    sys.exit(main())
