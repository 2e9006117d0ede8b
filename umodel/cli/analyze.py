"""``umodel analyze CONFIG.toml [--json]``: the paper's Sections 4-5 measured on a run."""

from __future__ import annotations

from ..analysis import energy_analysis
from ..errors import ConfigError
from .common import print_json
from .simulate import add_engine_option, load_with_overrides, notifier

__all__ = ["add_parser", "main"]


def add_parser(sub):
    p = sub.add_parser("analyze", help="energy ratios and small-gain bound of a run",
                       description="Run a U-model IMC loop and measure Eq. 28, 32, 35-38.")
    p.add_argument("config", help="run configuration (TOML)")
    p.add_argument("--seed", type=int)
    p.add_argument("--steps", type=int)
    p.add_argument("--json", action="store_true", help="print one JSON object on stdout")
    add_engine_option(p)
    return p


def main(args) -> int:
    from ..engine import build, simulate
    cfg = load_with_overrides(args)
    if cfg.controller is not None and cfg.controller["type"] == "pid":
        # (checked before the build: a tuned PID would be tuned first)
        raise ConfigError("controller.type", "analyze needs a U-model controller, got pid")
    notify = notifier("analyze")
    b = build(cfg, args.engine, notify)
    res = simulate(b.plant, b.controller, b.reference, b.noise, cfg.steps, b.warmup,
                   engine=args.engine, notify=notify)
    out = energy_analysis(res, b.true_theta)
    out.pop("per_step", None)
    out["estimator"] = b.controller.config.estimator
    out["learning_rate"] = b.controller.config.learning_rate
    out["diverged"] = bool(res.diverged)
    out["relative_rmse"] = res.metrics["relative_rmse"]
    if args.json:
        print_json(out)
    else:
        for k, v in _flat(out):
            print(f"{k:>44}: {_human(v)}")
    return 0


def _flat(d: dict, prefix: str = ""):
    """``(dotted key, value)`` pairs, nested tables flattened (the human summary)."""
    for k, v in d.items():
        if isinstance(v, dict):
            yield from _flat(v, f"{prefix}{k}.")
        else:
            yield f"{prefix}{k}", v


def _human(v) -> str:
    if isinstance(v, bool):
        return "yes" if v else "no"
    if isinstance(v, float):
        short = f"{v:.4g}"
        # a ratio just below 1 (the energy ratios) must not print as 1
        return f"{v:.12g}" if float(short) == 1.0 and v != 1.0 else short
    if isinstance(v, (list, tuple)):
        return ", ".join(_human(x) for x in v)
    return "n/a" if v is None else str(v)
