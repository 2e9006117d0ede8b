"""``umodel simulate CONFIG.toml [--seed N] [--steps N] [--json] [--log FILE] [--plot FILE]``
(docs/contract.md section 2)."""

from __future__ import annotations

import argparse

import sys

from ..config import load_config
from ..config.run import MAX_STEPS
from ..control.imc import DIVERGENCE_FACTOR
from .common import (LOG_FORMATS, check_output_path, print_json, replaced_atomically,
                     write_log)

__all__ = ["add_parser", "main", "describe_controller", "add_engine_option", "notifier"]


def add_parser(sub):
    p = sub.add_parser("simulate", help="run one closed loop from a TOML configuration",
                       description="Run one closed loop and report its tracking metrics.")
    p.add_argument("config", help="run configuration (TOML)")
    p.add_argument("--seed", type=int, help="override the configuration's seed")
    p.add_argument("--steps", type=int, help="override the number of samples")
    p.add_argument("--json", action="store_true", help="print one JSON object on stdout")
    p.add_argument("--log", metavar="FILE",
                   help=f"write the sampled signals ({', '.join(LOG_FORMATS)})")
    p.add_argument("--plot", metavar="FILE", help="write a tracking figure (.png, .pdf, .svg)")
    add_engine_option(p)
    return p


def add_engine_option(p):
    """``--engine {auto,fast,python}`` (:mod:`umodel.engine`)."""
    p.add_argument("--engine", choices=("auto", "fast", "python"), default="auto",
                   help="compiled kernels (fast), the readable reference (python), or "
                        "the compiled kernels where they cover the run (auto, default; "
                        "one line on stderr when they do not)")


def notifier(command: str):
    """One-line messages of :mod:`umodel.engine` on stderr, named by the command."""
    import sys

    def notify(message: str):
        print(f"umodel {command}: {message}", file=sys.stderr, flush=True)
    return notify


def describe_controller(cfg) -> str:
    spec = cfg.controller
    if spec is None:
        from ..config import default_imc
        imc = default_imc(cfg.plant)
        return f"U-model IMC (default: M={imc.degree}, {imc.estimator} {imc.learning_rate:g})"
    if spec["type"] == "pid":
        return "PID" + (" (tuned)" if "kp" not in spec else "")
    imc = spec["imc"]
    return f"U-model IMC (M={imc.degree}, {imc.a0.kind}, {imc.estimator} {imc.learning_rate:g})"


def load_with_overrides(args):
    from ..errors import ConfigError
    cfg = load_config(args.config)
    if args.seed is not None and args.seed < 0:
        raise ConfigError("--seed", f"expected an integer >= 0, got {args.seed}")
    if args.steps is not None and not 1 <= args.steps <= MAX_STEPS:
        raise ConfigError("--steps", f"expected an integer 1 .. {MAX_STEPS}, got "
                                     f"{args.steps if args.steps < 10 ** 18 else 'more'}")
    if args.seed is not None and args.seed >= 2 ** 63:
        raise ConfigError("--seed", "expected an integer < 2**63")
    if args.seed is not None or args.steps is not None:
        cfg = cfg.with_overrides(seed=args.seed, steps=args.steps)
    return cfg


def main(args: argparse.Namespace) -> int:
    cfg = load_with_overrides(args)
    if args.log is not None:
        check_output_path(args.log, "--log", LOG_FORMATS)
    if args.plot is not None:
        check_output_path(args.plot, "--plot", (".png", ".pdf", ".svg"))
    from ..engine import run
    result = run(cfg, args.engine, notify=notifier("simulate"))
    if args.log is not None:
        write_log(result, args.log)
    if args.plot is not None:
        from ..analysis.figures import tracking_figure
        with replaced_atomically(args.plot) as tmp:
            tracking_figure(result, tmp, title=f"{cfg.plant.kind}: "
                                               f"{describe_controller(cfg)}, seed {cfg.seed}",
                            warmup=result.warmup)
    summary = result.summary()
    if args.json:
        print_json(summary)
    else:
        print_summary(summary, cfg)
    if summary.get("invalid"):
        # the results are written all the same, but the run is no result: exit status 1
        print(f"umodel simulate: failed: the run's results are invalid "
              f"({invalid_reason(summary)})", file=sys.stderr)
        return 1
    return 0


def invalid_reason(s: dict) -> str:
    """Why a summary is ``invalid`` (docs/contract.md section 2), in words."""
    why = []
    run, steps = s.get("steps_run"), s.get("steps")
    if s.get("diverged") and run is not None and steps is not None and run < steps:
        # the simulator stops when the plant's own output leaves the finite range
        why.append(f"the plant's output was not finite, or beyond the divergence bound "
                   f"{DIVERGENCE_FACTOR:g} x (1 + max |r|), at sample {run}: the run stopped "
                   f"after {run} of {steps} samples")
    if s.get("rejected_samples"):
        why.append(f"{s['rejected_samples']} of {s['steps_run']} measurements were not "
                   f"finite and were rejected")
    if any(v is None for k in ("rmse", "iae", "ise", "max_abs_error")
           for v in s.get(k) or [None]) or s.get("u_saturated_fraction") is None:
        why.append("some metrics are not finite numbers")
    return "; ".join(why) or "see the summary"


def _fmt(v):
    return f"{'n/a':>10}" if v is None else f"{v:10.4g}"


def _plural(n: int, word: str) -> str:
    return f"{n} {word}{'s' * (n != 1)}"


def print_summary(s: dict, cfg):
    kind = cfg.plant.kind
    if kind == "plant":             # a user's Plant that does not name its kind
        kind = type(cfg.plant).__name__
    print(f"plant {kind} ({_plural(s['outputs'], 'output')}, "
          f"{_plural(s['inputs'], 'input')}), "
          f"{describe_controller(cfg)}, {s['steps']} steps, seed {cfg.seed}")
    names = cfg.plant.output_names_or_default()
    print(f"{'output':>10} {'rmse':>10} {'rel. rmse':>10} {'iae':>10} {'max |e|':>10}")
    for i, n in enumerate(names):
        print(f"{n:>10} {_fmt(s['rmse'][i])} {_fmt(s['relative_rmse'][i])} "
              f"{_fmt(s['iae'][i])} {_fmt(s['max_abs_error'][i])}")
    sat = s["u_saturated_fraction"]
    sat = "n/a" if sat is None else f"{100 * sat:.1f}%"
    print(f"inputs on a limit: {sat} of samples; "
          f"singular Jacobians: {s['singular_jacobian_steps']}; "
          f"unreachable targets: {s['unreachable_steps']}")
    if s.get("reexcitations"):
        print(f"supervisor: {s['reexcitations']} re-excitation(s)")
    if s.get("handover_at") is not None:
        spec = cfg.controller
        select = spec is not None and spec.get("imc") is not None \
            and spec["imc"].structure == "select"
        grown = (f", its model grown to {s['structure']['input_lags']} input lags from the "
                 f"run's data" if s.get("structure") and not select else "")
        print(f"supervisor: handed over to the receding horizon (N = {s.get('horizon')}) "
              f"at step {s['handover_at']}{grown}: the one-step inverse kept an input on "
              f"a limit or its target out of reach while the error persisted, or "
              f"chattered (S4, S5: typical of non-minimum-phase, slow or dead-time plants, "
              f"and of a model that does not fit the plant); a horizon from the start "
              f"([controller] horizon, with input_lags covering any dead time) may do "
              f"better, docs/results-literature.md")
    if s["diverged"]:
        if s["steps_run"] < s["steps"] and s["diverged_at"] == s["steps_run"]:
            print(f"DIVERGED at step {s['diverged_at']}: the plant's output was not "
                  f"finite or left every bound there, and the run stopped")
        elif s["steps_run"] < s["steps"]:
            print(f"DIVERGED at step {s['diverged_at']}: the controller left the loop "
                  f"there (input held); the plant's output then was not finite or left "
                  f"every bound at step {s['steps_run']}, where the run stopped")
        else:
            print(f"DIVERGED at step {s['diverged_at']}: the controller left the loop "
                  f"there and the input was held to the end (the metrics include that)")
    print(f"{s['seconds']:.2f} s")
