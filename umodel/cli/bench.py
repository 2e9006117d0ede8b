"""``umodel bench [--json]``: the performance figures (the suite is
:mod:`umodel.perf.suite`; what each figure means is documented there)."""

from __future__ import annotations

from ..perf.suite import human_summary, run_bench

__all__ = ["add_parser", "main", "run_bench"]


def add_parser(sub):
    p = sub.add_parser("bench", help="performance figures of the compiled fast path",
                       description="Time the compiled controller step, closed loop and "
                                   "batch, with the reference and python-control loops "
                                   "for comparison.")
    p.add_argument("--json", action="store_true", help="print one JSON object on stdout")
    p.add_argument("--steps", type=int, default=3000,
                   help="samples of the heat-exchanger run (default 3000)")
    p.add_argument("--batch", type=int, default=32, help="runs in the batch (default 32)")
    p.add_argument("--compare-steps", type=int, default=None,
                   help="samples of the slow reference / python-control loops and of the "
                        "compiled loop they are compared with (default: --steps, the "
                        "whole run; about 3 s each for 3000)")
    p.add_argument("--rounds", type=int, default=3,
                   help="interleaved rounds of the per-sample step timings (generic, "
                        "specialised, padasip); the best round's figures are reported "
                        "(default 3)")
    p.add_argument("--no-compile", action="store_true",
                   help="skip the (slow) compile-cost measurement in a fresh process")
    return p



def main(args) -> int:
    from ..cli.common import print_json
    from ..errors import ConfigError
    for name in ("steps", "batch", "compare_steps", "rounds"):
        if getattr(args, name) is not None and getattr(args, name) < 1:
            raise ConfigError(f"--{name.replace('_', '-')}", "expected an integer >= 1")
    out = run_bench(args.steps, args.batch, args.compare_steps, not args.no_compile,
                    args.rounds)
    if args.json:
        print_json(out)
    else:
        print(human_summary(out))
    return 0
