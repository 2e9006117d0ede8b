"""``umodel realtime CONFIG --rate HZ --duration S [--plant-address udp://HOST:PORT
[--key-file FILE] | --serial PORT] [--log FILE.csv] [--json]``: the controller in a
fixed-rate loop.

Without ``--plant-address`` or ``--serial`` the configured plant runs in this process
(on the real clock, or with ``--virtual-time`` on a virtual clock: deterministic, as fast
as the machine goes). Exit status: 0 at the end of the run, 1 if the plant stopped
answering, the loop stalled, diverged, could not hold the rate, or the plant server
rejected more than ``--max-rejected-inputs`` of its inputs or refused its session
(one-line reason on stderr; the summary still printed if the loop ran, not when it could
not start), 130 after Ctrl-C or SIGTERM (safe state, log closed, summary printed), 2 for
a bad configuration or option (every option is checked before the configuration is
built: a PID is tuned only for a run that can start).
"""

from __future__ import annotations

import argparse
import math
import signal
import sys

from ..config import build, load_config
from ..errors import ConfigError
from ..realtime.loop import MAX_RATE, MAX_REJECTED_INPUTS, MAX_SAMPLES
from .common import check_output_path, enter_realtime, print_json

__all__ = ["add_parser", "main"]


def add_parser(sub):
    p = sub.add_parser("realtime", help="run the controller at a fixed rate against a rig",
                       description="Run the configured controller in a fixed-rate loop on "
                                   "absolute deadlines against the plant server, a serial "
                                   "board, or the plant in-process.")
    p.add_argument("config", help="run configuration (TOML)")
    p.add_argument("--rate", type=float, required=True, metavar="HZ", help="samples per second")
    p.add_argument("--duration", type=float, required=True, metavar="S", help="seconds to run")
    rig = p.add_mutually_exclusive_group()
    rig.add_argument("--plant-address", metavar="udp://HOST:PORT",
                     help="the plant server to control (an address off loopback needs "
                          "--key-file)")
    rig.add_argument("--serial", metavar="PORT",
                     help="a board on a serial line (device path or pyserial URL)")
    p.add_argument("--baud", type=int, default=115200, help="serial baud rate")
    p.add_argument("--key-file", metavar="FILE",
                   help="shared key of the plant server's link (the server's --key-file): "
                        "every packet carries an HMAC under it")
    p.add_argument("--max-rejected-inputs", type=int, default=MAX_REJECTED_INPUTS,
                   metavar="N",
                   help="stop (exit 1) once the plant server has rejected more than N of "
                        f"this loop's inputs (default {MAX_REJECTED_INPUTS})")
    p.add_argument("--virtual-time", action="store_true",
                   help="in-process plant on a virtual clock (deterministic)")
    p.add_argument("--log", metavar="FILE.csv", help="one CSV row per sample, crash-safe")
    p.add_argument("--rt-priority", type=int, metavar="N",
                   help="run under SCHED_FIFO at priority N (1-99; needs permission; "
                        "default: the normal scheduler)")
    p.add_argument("--json", action="store_true", help="print one JSON object at the end")
    p.add_argument("--seed", type=int, help="override the configuration's seed")
    p.add_argument("--read-timeout-ms", type=float, metavar="MS",
                   help="longest wait for a reading (default half a period)")
    p.add_argument("--watchdog-s", type=float, metavar="S",
                   help="stop (safe state, exit 1) after S seconds without a fresh reading "
                        "or with the loop stalled (default max(0.25 s, 25 periods))")
    p.add_argument("--max-miss-fraction", type=float, default=0.9, metavar="F",
                   help="refuse the rate if more than F of the first second's deadlines are "
                        "missed (default 0.9; 1 never refuses)")
    p.add_argument("--spin-us", type=float, default=200.0, metavar="US",
                   help="spin (busy-wait) this long before each deadline instead of sleeping")
    p.add_argument("--engine", choices=("auto", "fast", "fast-specialised", "python"),
                   default="auto",
                   help="controller step compiled (fast) or the readable reference (python); "
                        "auto: compiled where it covers the configuration; "
                        "fast-specialised: compiled for this model's shape (a third faster, "
                        "the same numbers; about 20-25 s to compile on a shape's first use "
                        "with two CPUs, before the loop starts)")
    p.add_argument("--live", action="store_true",
                   help="live statistics on stderr every second (default: if stderr is a "
                        "terminal)")
    return p


def _check(value, option, low=0.0, high=math.inf, strict=True):
    if value is None:
        return None
    ok = math.isfinite(value) and (value > low if strict else value >= low) and value <= high
    if not ok:
        raise ConfigError(option, f"expected a number {'>' if strict else '>='} {low:g}"
                                  + (f" and <= {high:g}" if math.isfinite(high) else "")
                                  + f", got {value}")
    return value


def _live_printer(tty: bool):
    def show(s):
        line = (f"release {s['release']:>7}  misses {s['deadline_misses']:>5}  "
                f"jitter p99 {s['jitter_us_p99']:7.0f} us  compute p99 "
                f"{s['compute_us_p99']:7.0f} us  lost {s['packets_lost']}  stale "
                f"{s['stale_samples']}  rejected {s['rejected_readings']}")
        sys.stderr.write(("\r" + line) if tty else (line + "\n"))
        sys.stderr.flush()
    return show


def main(args: argparse.Namespace) -> int:
    from ..realtime import (CsvLogWriter, LoopOptions, RateError, RealClock,
                            SerialHardware, SimulatedHardware, UDPHardware, VirtualClock,
                            log_columns, parse_udp_address, run_loop, spec_of_plant)
    from ..realtime.security import key_file_warning, load_key, require_key
    # every option first (nothing built, nothing tuned, no file touched), then the file
    rate = _check(args.rate, "--rate", high=MAX_RATE)
    duration = _check(args.duration, "--duration")
    _check(args.read_timeout_ms, "--read-timeout-ms", high=60000.0)
    _check(args.watchdog_s, "--watchdog-s", high=3600.0)
    _check(args.max_miss_fraction, "--max-miss-fraction", high=1.0, strict=False)
    _check(args.spin_us, "--spin-us", strict=False, high=1e6)
    if not 0 <= args.max_rejected_inputs <= 10 ** 9:
        raise ConfigError("--max-rejected-inputs", f"expected 0 to 1000000000, got "
                                                   f"{args.max_rejected_inputs}")
    if not 1 <= args.baud <= 100_000_000:
        raise ConfigError("--baud", f"expected 1 to 100000000, got {args.baud}")
    if args.seed is not None and args.seed < 0:
        raise ConfigError("--seed", f"expected an integer >= 0, got {args.seed}")
    if args.rt_priority is not None and not 1 <= args.rt_priority <= 99:
        raise ConfigError("--rt-priority", f"expected 1-99, got {args.rt_priority}")
    if rate * duration > MAX_SAMPLES + 0.5:
        raise ConfigError("--duration", f"{duration:g} s at {rate:g} Hz is "
                                        f"{rate * duration:.4g} samples, more than the limit "
                                        f"of {MAX_SAMPLES} per run ({MAX_SAMPLES / rate:g} s "
                                        f"at this rate)")
    samples = int(round(rate * duration))
    if samples < 1:
        raise ConfigError("--duration", f"{duration:g} s at {rate:g} Hz is less than one sample")
    if args.virtual_time and (args.plant_address is not None or args.serial is not None):
        raise ConfigError("--virtual-time", "only for the in-process plant")
    if args.serial is not None and not args.serial:
        raise ConfigError("--serial", "expected a device path or a pyserial URL, got ''")
    key = None
    if args.key_file is not None:
        if args.plant_address is None:
            raise ConfigError("--key-file", "only for a plant server (--plant-address)")
        key = load_key(args.key_file)
    if args.plant_address is not None:
        host, port = parse_udp_address(args.plant_address)
        require_key(host, port, key, "--plant-address")
    if args.log is not None:
        check_output_path(args.log, "--log", (".csv",))
    cfg = load_config(args.config)
    try:
        cfg = cfg.with_overrides(seed=args.seed, steps=samples)
    except ConfigError as exc:
        if exc.path == "steps":   # the run's length comes from --rate x --duration here
            raise ConfigError("--duration", f"{duration:g} s at {rate:g} Hz is {samples} "
                                            f"samples: {exc.detail}") from None
        if exc.path != "metrics.warmup":
            raise
        # the run's length comes from --rate x --duration here, not from the file's steps
        raise ConfigError("--duration", f"{duration:g} s at {rate:g} Hz is {samples} "
                                        f"samples, not more than the file's metrics.warmup "
                                        f"of {cfg.warmup}: run longer or lower the warmup") \
            from None
    _check_engine(cfg, args.engine)
    if key is not None and (why := key_file_warning(args.key_file)):
        print(f"umodel realtime: warning: {why}", file=sys.stderr)
    built = build(cfg)
    plant = built.plant
    from .simulate import notifier
    controller = _controller_for(built, args.engine, notifier("realtime"))
    spec = spec_of_plant(plant)
    clock = VirtualClock() if args.virtual_time else RealClock(spin_s=args.spin_us * 1e-6)
    if args.plant_address is not None:
        hw, where = UDPHardware(args.plant_address, spec, key=key), args.plant_address
    elif args.serial is not None:
        hw, where = SerialHardware(args.serial, spec, args.baud), args.serial
    else:
        hw = SimulatedHardware(plant, clock, rate, noise=built.noise)
        where = "in-process" + (" (virtual time)" if args.virtual_time else "")
    opts = LoopOptions(
        rate=rate, samples=samples, warmup=built.warmup,
        read_timeout=None if args.read_timeout_ms is None else args.read_timeout_ms * 1e-3,
        watchdog=args.watchdog_s, max_miss_fraction=args.max_miss_fraction,
        max_rejected_inputs=args.max_rejected_inputs)
    tty = sys.stderr.isatty()
    live = _live_printer(tty) if (args.live or tty) and not args.virtual_time else None
    old = enter_realtime("realtime", args.rt_priority)
    log = None
    try:
        hw.open()
        served = getattr(hw, "server_rate", None)
        if served and abs(served - rate) > 1e-9 * rate:
            print(f"umodel realtime: warning: the plant server runs at {served:g} samples/s, "
                  f"the loop at {rate:g} Hz: expect stale or skipped samples", file=sys.stderr)
        try:
            if args.log is not None:
                try:
                    # written beside the path until the rate has held for a second: a
                    # run refused at start leaves the path as it was
                    log = CsvLogWriter(args.log, log_columns(spec), provisional=True)
                except OSError as exc:
                    raise ConfigError("--log", f"cannot write {args.log!r}: "
                                               f"{exc.strerror or exc}")
            try:
                result = run_loop(hw, controller, built.reference, opts, clock, log, live)
            except RateError:
                if log is not None:  # remove the provisional file this run created
                    log.discard()
                    log = None
                raise
        finally:
            if log is not None:
                log.close()
            hw.close()
    finally:
        signal.signal(signal.SIGTERM, old)
        if live is not None and tty:
            sys.stderr.write("\n")
    result.extra.update(hw.link_stats())   # with the safe input close() wrote
    summary = result.summary()
    summary.update({"plant": plant.kind, "rig": where, "log": args.log,
                    "log_rows": None if args.log is None else result.samples,
                    "max_rejected_inputs": args.max_rejected_inputs})
    if args.json:
        print_json(summary)
    else:
        _print_summary(summary)
    refused = summary.get("server_refused_packets")
    if refused:
        print(f"umodel realtime: warning: the plant server refused {refused} packets that "
              f"were not this loop's (malformed, unauthenticated, or from another address "
              f"or session): something else is sending to it", file=sys.stderr)
    reason = result.stop_reason
    if reason is None:
        return 0
    print(f"umodel realtime: stopped: {reason}", file=sys.stderr)
    return 130 if reason.startswith("interrupted") else 1


def _check_engine(cfg, engine: str) -> None:
    """Refuse ``--engine fast``/``fast-specialised`` for a controller the compiled step does
    not cover, from the configuration alone (before a PID is tuned or a model built)."""
    if engine not in ("fast", "fast-specialised"):
        return
    spec = cfg.controller
    if spec is not None and spec["type"] != "umodel-imc":
        raise ConfigError("--engine", f"the compiled engine is for the U-model IMC only "
                                      f"(controller.type is {spec['type']!r})")
    try:
        from ..fast.layout import supports_controller
    except ImportError as exc:  # numba missing
        raise ConfigError("--engine", f"the compiled engine is unavailable: {exc}")
    from ..config.run import default_imc
    imc = spec["imc"] if spec is not None else default_imc(cfg.plant)
    if not supports_controller(imc):
        from ..fast.layout import _not_covered
        field, why = _not_covered(imc)
        raise ConfigError("--engine", f"the compiled engine does not cover this "
                                      f"controller configuration ({field}: {why})")


def _controller_for(built, engine: str, notify=None):
    """The built controller, or its compiled twin (same algorithm, same state and rng);
    a compile of its kernels is announced through ``notify``."""
    from ..control.imc import UModelIMC
    ctrl = built.controller
    required = engine in ("fast", "fast-specialised")
    if engine == "python" or not isinstance(ctrl, UModelIMC):
        if required and not isinstance(ctrl, UModelIMC):
            raise ConfigError("--engine", "the compiled engine is for the U-model IMC only")
        return ctrl
    try:
        from ..fast import FastIMC
        from ..fast.layout import supports_controller
    except ImportError as exc:  # numba missing
        if required:
            raise ConfigError("--engine", f"the compiled engine is unavailable: {exc}")
        return ctrl
    if not supports_controller(ctrl.config, ctrl.model):
        if required:
            raise ConfigError("--engine", "the compiled engine does not cover this "
                                          "controller configuration")
        return ctrl
    from ..control.imc import hands_over
    from ..fast import prepare
    from ..fast.layout import horizon_covers
    specialise = engine == "fast-specialised"
    # the supervisor's hand-over watched live around the compiled step (FastIMC)
    live = hands_over(ctrl.config) and horizon_covers(ctrl.model)
    hz = ("horizon_s",) if ctrl.config.horizon.horizon > 1 or live else ()
    if specialise:
        from ..fast import specialise as spec
        m = ctrl.model
        if notify and not spec.is_cached(m.p, m.m, m.degree, m.n_features0, m.n_features):
            notify(f"compiling the kernels specialised on this model's shape once, about "
                   f"{spec.COMPILE_ESTIMATE_S} s (cached for later runs)")
    # the specialised step compiles in FastIMC below; the horizon's kernel is shared
    # (a hand-over that grows the model goes on on the generic step: loaded up front too)
    prepare(hz if specialise and not live else ("imc_step",) + hz, notify)
    fast = FastIMC.from_reference(ctrl, info=True, specialise=specialise,
                                  live_handover=live)
    # load (or compile) the kernels before the first deadline: one step of a throwaway
    # twin with its own generator, so the real controller's state and rng are untouched
    import numpy as np
    spare = FastIMC(ctrl.model, ctrl.config, ctrl.u_min, ctrl.u_max,
                    np.random.default_rng(0), u_rest=ctrl.u_prev, info=True,
                    specialise=specialise)
    spare.step(np.zeros(ctrl.model.p), np.zeros(ctrl.model.p))
    return fast


def _fmt(v, unit=""):
    return "n/a" if v is None else f"{v:.0f}{unit}"


def _print_summary(s):
    print(f"{s['plant']} at {s['rate_hz']:g} Hz against {s['rig']}: {s['samples']} samples "
          f"of {s['releases']} releases in {s['seconds']:.2f} s")
    frac = s["deadline_miss_fraction"]
    print(f"deadline misses {s['deadline_misses']} ({0 if frac is None else 100 * frac:.2f}%), "
          f"overruns {s['overruns']}, skipped {s['skipped_releases']}")
    print(f"jitter p50 {_fmt(s['period_jitter_us_p50'], ' us')}, p99 "
          f"{_fmt(s['period_jitter_us_p99'], ' us')}; controller step p50 "
          f"{_fmt(s['compute_us_p50'], ' us')}, p99 {_fmt(s['compute_us_p99'], ' us')}")
    print(f"packets lost {s['packets_lost']}, stale samples {s['stale_samples']}, rejected "
          f"readings {s['rejected_readings']}, late replies {s['late_replies']}")
    if "server_refused_packets" in s:
        print(f"inputs sent {s['inputs_sent']}, accepted by the server "
              f"{s['inputs_accepted']}, rejected {s['inputs_rejected']}; packets not of "
              f"this loop refused by the server {s['server_refused_packets']}")
    rmse = ", ".join("n/a" if v is None else f"{v:.4g}" for v in s["rmse"])
    print(f"rmse [{rmse}]" + ("  DIVERGED" if s["diverged"] else ""))
