"""``umodel plant-server CONFIG --address udp://HOST:PORT [--rate HZ] [--duration S]
[--drop F] [--delay-ms MS] [--delay-fraction F] [--duplicate F] [--reorder F] [--nan F]
[--seed N] [--watchdog-s S] [--key-file FILE] [--session-timeout-s S] [--json]``: a
configured plant in real time over UDP.

The plant advances one sample every ``1/rate`` seconds on the server's own clock (see
:mod:`umodel.realtime.server`). It prints ``listening on udp://HOST:PORT`` when ready (port 0
picks a free port) and, at the end, its counters. With ``--json`` stdout carries only the
counters' JSON object and the ``listening`` line goes to stderr. An address that is not
loopback (``0.0.0.0`` among them) is refused without ``--key-file`` (exit 2).
"""

from __future__ import annotations

import argparse
import math
import signal
import sys

import numpy as np

from ..config import load_config
from ..errors import ConfigError
from ..realtime.server import SESSION_TIMEOUT
from .common import enter_realtime, print_json

__all__ = ["add_parser", "main"]


def add_parser(sub):
    p = sub.add_parser("plant-server", help="serve a configured plant in real time over UDP",
                       description="Serve the plant of a run configuration over UDP, "
                                   "advancing on its own real-time clock, with fault modes "
                                   "for tests.")
    p.add_argument("config", help="run configuration (TOML); its [plant] is served")
    p.add_argument("--address", required=True, metavar="udp://HOST:PORT",
                   help="where to listen (PORT 0: any free port, printed on stdout); an "
                        "address off loopback needs --key-file")
    p.add_argument("--key-file", metavar="FILE",
                   help="shared key (16-4096 bytes; the loop's --key-file): every packet "
                        "must carry an HMAC under it")
    p.add_argument("--session-timeout-s", type=float, default=SESSION_TIMEOUT, metavar="S",
                   help="a loop's session may be taken over by a new one after S seconds "
                        f"without a packet from it (default {SESSION_TIMEOUT:g})")
    p.add_argument("--rate", type=float, metavar="HZ",
                   help="plant samples per second (default 1 / the plant's sample time)")
    p.add_argument("--duration", type=float, metavar="S",
                   help="stop after S seconds (default: until Ctrl-C or SIGTERM)")
    p.add_argument("--drop", type=float, default=0.0, metavar="FRACTION",
                   help="share of replies never sent")
    p.add_argument("--delay-ms", type=float, default=0.0, metavar="MS",
                   help="delay replies by MS milliseconds")
    p.add_argument("--delay-fraction", type=float, default=1.0, metavar="FRACTION",
                   help="share of replies --delay-ms applies to (default all)")
    p.add_argument("--duplicate", type=float, default=0.0, metavar="FRACTION",
                   help="share of replies sent twice")
    p.add_argument("--reorder", type=float, default=0.0, metavar="FRACTION",
                   help="share of replies held back and sent after the next one")
    p.add_argument("--nan", type=float, default=0.0, metavar="FRACTION",
                   help="share of replies whose outputs are NaN (a failed sensor)")
    p.add_argument("--seed", type=int, help="seed of faults and noise (default: the "
                                            "configuration's seed)")
    p.add_argument("--no-noise", action="store_true",
                   help="serve noise-free outputs even if the plant has noise_snr_db")
    p.add_argument("--watchdog-s", type=float, default=0.5, metavar="S",
                   help="hold the safe input after S seconds without an input")
    p.add_argument("--rt-priority", type=int, metavar="N",
                   help="run under SCHED_FIFO at priority N (1-99; needs permission; "
                        "default: the normal scheduler)")
    p.add_argument("--json", action="store_true", help="print the counters as JSON at the end")
    return p


def _positive(value, option, allow_none=False, high=math.inf):
    if value is None and allow_none:
        return None
    if value is None or not math.isfinite(value) or value <= 0 or value > high:
        raise ConfigError(option, "expected a number > 0"
                                  + (f" and <= {high:g}" if math.isfinite(high) else "")
                                  + f", got {value}")
    return value


def main(args: argparse.Namespace) -> int:
    from ..config.run import make_reference
    from ..realtime import Faults, PlantServer, parse_udp_address
    from ..realtime.security import key_file_warning, load_key, require_key
    from ..signals import noise_std
    # the options first, then the file
    host, port = parse_udp_address(args.address, "--address")
    key = None if args.key_file is None else load_key(args.key_file)
    require_key(host, port, key, "--address")
    _positive(args.rate, "--rate", allow_none=True, high=20000.0)
    duration = _positive(args.duration, "--duration", allow_none=True, high=1e9)
    _positive(args.watchdog_s, "--watchdog-s", high=3600.0)
    _positive(args.session_timeout_s, "--session-timeout-s", high=86400.0)
    if args.seed is not None and args.seed < 0:
        raise ConfigError("--seed", f"expected an integer >= 0, got {args.seed}")
    if args.rt_priority is not None and not 1 <= args.rt_priority <= 99:
        raise ConfigError("--rt-priority", f"expected 1-99, got {args.rt_priority}")
    faults = Faults(drop=args.drop, delay_ms=args.delay_ms, delay_fraction=args.delay_fraction,
                    duplicate=args.duplicate, reorder=args.reorder, nan=args.nan)
    cfg = load_config(args.config)
    plant = cfg.plant
    rate = args.rate or 1.0 / plant.dt
    if key is not None and (why := key_file_warning(args.key_file)):
        print(f"umodel plant-server: warning: {why}", file=sys.stderr)
    seed = cfg.seed if args.seed is None else args.seed
    r_rng, f_rng = (np.random.default_rng(s) for s in np.random.SeedSequence(seed).spawn(2))
    std = None
    if cfg.noise_snr_db is not None and not args.no_noise:
        ref = make_reference(cfg.reference, plant, cfg.steps + 1, r_rng)
        std = noise_std(ref[:cfg.steps], cfg.noise_snr_db)
    server = PlantServer(plant, host, port, rate, faults, f_rng, noise_std=std,
                         watchdog=args.watchdog_s, key=key,
                         session_timeout=args.session_timeout_s)
    old = enter_realtime("plant-server", args.rt_priority)
    try:
        print(f"listening on {server.address} (plant {plant.kind}, {plant.p} outputs, "
              f"{plant.m} inputs, {rate:g} samples/s"
              + (", key required" if key is not None else "") + ")", flush=True,
              file=sys.stderr if args.json else sys.stdout)
        stats = server.serve(duration)
    finally:
        signal.signal(signal.SIGTERM, old)
        server.close()
    if args.json:
        print_json(stats)
    else:
        served = ", ".join(f"{k} {v}" for k, v in stats.items() if v)
        print("served " + (served or "nothing (no sample ticked)"), flush=True)
    return 0


