"""Real-time figures: the loop against the plant server on loopback.

For each configuration and rate, starts ``umodel plant-server`` and ``umodel realtime``
as separate processes on 127.0.0.1 and reports ``deadline_misses``, jitter p50/p99 and
``compute_us_p99``; then the 5%-drop check (runs to the end, not diverged, RMSE within
2x of the fault-free run). A "loop only" row runs a fixed-gain PID on the same plant, to
separate the cost of the loop and the transport from the cost of the controller step.

    PYTHONPATH=$PWD python benchmarks/realtime_bench.py [--duration 10] [--rates 500,1000]
        [--config examples/heat_exchanger.toml ...] [--key-file link.key] [--json out.json]

``--key-file`` gives both processes the shared key (every packet then carries an HMAC).

The figures depend on the machine and on what else runs on it: report them with the
machine's load (printed at the start).
"""

from __future__ import annotations

import argparse
import json
import os
import select
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
ENV = {**os.environ, "PYTHONPATH": str(ROOT)}
PRIO: tuple = ()
LOOP_EXTRA: tuple = ()
KEY: tuple = ()


def _server(config, rate, duration, *extra):
    extra = tuple(extra)
    proc = subprocess.Popen([sys.executable, "-m", "umodel", "plant-server", str(config),
                             "--address", "udp://127.0.0.1:0", "--rate", str(rate),
                             "--duration", str(duration), "--json",
                             *map(str, extra + PRIO + KEY)],
                            env=ENV, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    # --json: the line is on stderr, after a warning if real-time priority was refused
    deadline = time.monotonic() + 60
    line = "x"
    while line and not line.startswith("listening on "):
        ready, _, _ = select.select([proc.stderr], [], [], max(0.0, deadline - time.monotonic()))
        line = proc.stderr.readline() if ready else ""
    if not line.startswith("listening on "):
        proc.kill()
        raise RuntimeError(f"plant server did not start: {line!r}")
    return proc, line.split()[2]


def run_one(config, rate, duration, server_extra=(), loop_extra=()):
    proc, address = _server(config, rate, duration + 30, *server_extra)
    try:
        p = subprocess.run([sys.executable, "-m", "umodel", "realtime", str(config),
                            "--rate", str(rate), "--duration", str(duration),
                            "--plant-address", address, "--json", "--max-miss-fraction", "1",
                            *map(str, tuple(loop_extra) + LOOP_EXTRA + PRIO + KEY)],
                           env=ENV, capture_output=True, text=True, timeout=duration + 120)
        if p.returncode not in (0, 1):
            raise RuntimeError(p.stderr)
        return json.loads(p.stdout.strip().splitlines()[-1])
    finally:
        proc.terminate()
        try:
            proc.wait(timeout=10)
        except subprocess.TimeoutExpired:
            proc.kill()


def _pid_variant(config: Path, tmp: Path) -> Path:
    """The same run file with a fixed-gain PID (no tuning at start-up)."""
    import tomllib
    data = tomllib.loads(config.read_text())
    p = 2 if data["plant"]["type"] in ("heat-exchanger", "robot-arm") else 1
    lines = [line for line in config.read_text().splitlines()]
    out = []
    skip = False
    for line in lines:
        if line.strip().startswith("[controller]"):
            skip = True
            continue
        if skip and line.strip().startswith("["):
            skip = False
        if not skip:
            out.append(line)
    gains = ", ".join(["0.05"] * p)
    out += ["", "[controller]", 'type = "pid"', f"kp = [{gains}]", f"ki = [{gains}]",
            f"kd = [{', '.join(['0.0'] * p)}]"]
    path = tmp / (config.stem + "_pid.toml")
    path.write_text("\n".join(out) + "\n")
    return path


COLS = ("samples", "deadline_misses", "deadline_miss_fraction", "period_jitter_us_p50",
        "period_jitter_us_p99", "compute_us_p50", "compute_us_p99", "compute_us_max",
        "packets_lost", "stale_samples", "rmse", "diverged", "inputs_rejected",
        "server_refused_packets")


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--duration", type=float, default=10.0)
    ap.add_argument("--rates", default="500,1000")
    ap.add_argument("--config", action="append", type=Path)
    ap.add_argument("--no-pid", action="store_true", help="skip the loop-only PID rows")
    ap.add_argument("--no-drop", action="store_true", help="skip the 5%% drop check")
    ap.add_argument("--rt-priority", type=int,
                    help="run server and loop under SCHED_FIFO at this priority")
    ap.add_argument("--watchdog-s", type=float,
                    help="the loop's watchdog (default the loop's own: max(0.25 s, 25 periods))")
    ap.add_argument("--key-file", type=Path, help="shared key for both processes")
    ap.add_argument("--json", type=Path)
    args = ap.parse_args(argv)
    global PRIO, LOOP_EXTRA, KEY
    KEY = () if args.key_file is None else ("--key-file", args.key_file)
    PRIO = () if args.rt_priority is None else ("--rt-priority", args.rt_priority)
    LOOP_EXTRA = () if args.watchdog_s is None else ("--watchdog-s", args.watchdog_s)
    configs = args.config or [p for p in (ROOT / "examples" / "heat_exchanger.toml",
                                          ROOT / "examples" / "robot_arm.toml") if p.exists()]
    rates = [float(r) for r in args.rates.split(",")]
    print(f"# {os.cpu_count()} cores, load average {os.getloadavg()}, priority {PRIO or 'normal'}, "
          f"key {'yes' if KEY else 'no'}, {time.strftime('%Y-%m-%d %H:%M:%S')}", flush=True)
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for config in configs:
            variants = [("umodel-imc (config)", config)]
            if not args.no_pid:
                variants.append(("loop only (fixed PID)", _pid_variant(config, Path(tmp))))
            for label, path in variants:
                for rate in rates:
                    s = run_one(path, rate, args.duration)
                    row = {"config": config.name, "controller": label, "rate_hz": rate,
                           **{k: s.get(k) for k in COLS}, "stop_reason": s.get("stop_reason")}
                    rows.append(row)
                    _print_row(row)
            if not args.no_drop:
                rate = rates[0]
                base = run_one(config, rate, args.duration)
                drop = run_one(config, rate, args.duration, ("--drop", 0.05, "--seed", 1))
                ratio = [d / b if b else None for d, b in zip(drop["rmse"], base["rmse"])]
                check = {"config": config.name, "rate_hz": rate, "check": "5% drop",
                         "ran_to_end": drop["stop_reason"] is None,
                         "diverged": drop["diverged"], "rmse_fault_free": base["rmse"],
                         "rmse_5pct_drop": drop["rmse"], "rmse_ratio": ratio,
                         "packets_lost": drop["packets_lost"],
                         "within_2x": all(r is not None and r < 2 for r in ratio)}
                rows.append(check)
                print("  " + json.dumps(check), flush=True)
    if args.json:
        args.json.write_text(json.dumps(rows, indent=1))
    return 0


def _print_row(r):
    f = r["deadline_miss_fraction"] or 0.0
    print(f"{r['config']:>22} {r['controller']:>22} {r['rate_hz']:6.0f} Hz  samples "
          f"{r['samples']:6d}  misses {r['deadline_misses']:6d} ({100 * f:5.1f}%)  jitter p50 "
          f"{r['period_jitter_us_p50']:7.1f} p99 {r['period_jitter_us_p99']:7.1f} us  compute "
          f"p50 {r['compute_us_p50']:7.1f} p99 {r['compute_us_p99']:8.1f} us  lost "
          f"{r['packets_lost']} stale {r['stale_samples']}  rmse "
          f"{[round(v, 3) if v is not None else None for v in r['rmse']]}"
          + (f"  STOPPED: {r['stop_reason']}" if r.get("stop_reason") else ""), flush=True)


if __name__ == "__main__":
    sys.exit(main())
