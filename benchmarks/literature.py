"""U-model control on plants from the literature, against the tuned PID and two anchors.

    python benchmarks/literature.py [--plants all] [--seeds 3] [--workers 1]
                                    [--controllers default,pid,...] [--rows FILE]
                                    [--engine auto] [--anchor-cache DIR]

Plants: ``benchmarks/literature_plants.py`` (each cited there). Per plant and seed: a
reference of reachable steady states (inputs drawn uniformly in the limits shrunk by 10%
at each end, each level held ``hold`` samples; ``np2-sine``: a sinusoid inside the
plant's steady-state range), 20 dB output noise, the metrics after the first hold.
Controllers:

``default``     the project's default U-model IMC (no ``[controller]`` table), on the
                compiled controller (``--engine auto``)
``default-python``  the same on the Python reference engine (the engine of the layers
                below: a loop that sits on its limits amplifies the last-bit differences
                of the two engines, so this is the baseline the layers compare with)
``coincidence`` the default with ``inverse = "coincidence"`` (umodel/control/coincidence.py)
``robust``      ``coincidence`` and ``supervisor`` together
``pid``         the project's tuned PID (``umodel.config.run.tuned_pid``), tuned once
                per plant (ITAE of noise-free runs)
``pid-noisy``   the same tuning with the runs' measurement noise in its simulations
                (white, of the standard deviation of seed 0's noise per output, one fixed
                draw): gains a tuning that sees the noise takes, usually gentler
``supervisor``  the default with ``supervisor = true`` (the default since the supervisor
                is on by default)
``no-supervisor``  the default with ``supervisor = false``
``handover-limits``  the default with ``supervisor_handover_unreachable = false`` and
                ``supervisor_handover_lags = 0``: the hand-over's window counts inputs on
                a limit only (S4), and the model stays at the hand-over (no S6)
``no-growth``   the default with ``supervisor_handover_lags = 0`` (no S6)
``held-off``    the default with ``supervisor_handover_held = false``: a pinned input
                resting inside the limits with its target out of reach does not count
                towards the hand-over (S4)
``structure``   the default with ``structure = "select"``
``horizon``     the default with ``horizon = N``, ``move_weight = w`` (per plant, below)
``horizon-lags4``  ``horizon`` with four output lags and two input lags in ``A_0``
                (the default has two and one): the model the plan predicts ``N``
                samples ahead with
``all``         the three together
``anchor-ss``   the exact steady-state input of each level, applied open loop
``anchor-mpc``  an exact-model predictive controller: the true plant equations from the
                true initial state, the same horizon, move weight, limits and preview,
                the same noisy measurements (their filtered difference to the exact
                model's output feeds back as in the IMC), solved by the same projected
                Gauss-Newton (finite-difference sensitivities of the true equations; the exact
                steady-state input of the last previewed level is one of its starts)

Each row is ``max_i relative_rmse_i`` of the run (docs/contract.md section 2).

Cost. The U-model controllers run on ``umodel.engine.simulate`` (``--engine auto``: the
compiled controller against the Python plant where the kernels cover the configuration,
the default; the Python reference for the optional layers). The anchors do not depend on
any controller, so their rows are cached on disk, one JSON file per plant, seed and
setup, keyed also by a hash of the sources that make them (this file's anchors, the
plants, the horizon solver): ``--anchor-cache``, by default
``$UMODEL_CACHE_DIR/literature-anchors``. A cached anchor row is the row the same
command computed; ``--no-anchor-cache`` recomputes.
"""

from __future__ import annotations

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
os.environ.setdefault("OMP_NUM_THREADS", "1")

import argparse                                          # noqa: E402
import json                                              # noqa: E402
import sys                                               # noqa: E402
import time                                              # noqa: E402
from concurrent.futures import ProcessPoolExecutor       # noqa: E402
from dataclasses import replace                          # noqa: E402
from pathlib import Path                                 # noqa: E402

import numpy as np                                       # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parent))
from literature_plants import LiteraturePlant, make_plant  # noqa: E402

#: per plant: reference hold, steps, horizon N, move weight, reference kind
SETUP = {
    "np1-hammerstein": dict(plant="np1-hammerstein", hold=200, steps=1200, N=10, w=0.01),
    "np2-steps": dict(plant="np2-rational", hold=200, steps=1200, N=10, w=0.01),
    "np2-sine": dict(plant="np2-rational", hold=200, steps=1200, N=10, w=0.01,
                     ref="sine"),
    "np3-cubic": dict(plant="np3-cubic", hold=200, steps=1200, N=10, w=0.01),
    "np-mimo": dict(plant="np-mimo", hold=200, steps=1200, N=10, w=0.01),
    "wiener": dict(plant="wiener", hold=200, steps=1200, N=10, w=0.01),
    "vdv-cstr": dict(plant="vdv-cstr", hold=200, steps=1200, N=20, w=0.01),
    "quad-tank-mp": dict(plant="quad-tank-mp", hold=300, steps=1500, N=20, w=0.01),
    "quad-tank-nmp": dict(plant="quad-tank-nmp", hold=300, steps=1500, N=80, w=0.01),
}
#: the non-minimum-phase plants of benchmarks/random_hammerstein.py (offset 5000), run
#: with --plants rh5000-10,rh5000-14,rh5000-23
SETUP.update({f"rh5000-{i}": dict(plant=f"rh5000-{i}", hold=300, steps=1500, N=30, w=0.01)
              for i in (10, 14, 23)})
LITERATURE = [c for c in SETUP if not c.startswith("rh")]
CONTROLLERS = ("default", "default-python", "pid", "pid-noisy", "supervisor", "no-supervisor",
               "structure", "horizon", "horizon-lags4", "coincidence", "handover-limits",
               "no-growth", "held-off", "robust", "all", "anchor-ss", "anchor-mpc")
DEFAULT_CONTROLLERS = ("default", "default-python", "pid", "supervisor", "structure", "horizon", "anchor-ss",
                       "anchor-mpc")


# ---------------------------------------------------------------- reference
def reference_for(plant, setup, seed):
    """``r(0..steps)`` and the steady-state input of each sample's level (NaN for the
    sinusoid, whose anchor-ss solves each sample's steady state instead)."""
    rng = np.random.default_rng([seed, 1])
    n, hold = setup["steps"] + 1, setup["hold"]
    span = plant.u_max - plant.u_min
    lo, hi = plant.u_min + 0.1 * span, plant.u_max - 0.1 * span
    if setup.get("ref") == "sine":
        y_lo = plant.steady_state(lo)
        y_hi = plant.steady_state(hi)
        mid, amp = 0.5 * (y_lo + y_hi), 0.35 * (y_hi - y_lo)
        t = np.arange(n)[:, None]
        r = mid + amp * np.sin(2 * np.pi * t / 50.0)
        r[:hold] = mid
        return r, None
    k = -(-n // hold)
    inputs = rng.uniform(lo, hi, (k, plant.m))
    inputs[0] = plant.rest_input()
    levels = np.array([plant.steady_state(u) for u in inputs])
    idx = np.minimum(np.arange(n) // hold, k - 1)
    return levels[idx], inputs[idx]


def noise_for(reference, steps, seed, snr=20.0):
    from umodel.signals import white_noise
    return white_noise(reference[:steps], snr, np.random.default_rng([seed, 2]))


# ------------------------------------------------------------------ anchors
class SteadyStateAnchor:
    """Applies the exact steady-state input of ``r(t+1)`` open loop."""

    def __init__(self, plant, reference, inputs):
        self.plant, self.ref, self.inputs = plant, reference, inputs
        self.t = 0
        self._cache = {}

    def step(self, y, r_next):
        t = self.t
        self.t += 1
        if self.inputs is not None:
            return self.inputs[min(t + 1, len(self.inputs) - 1)].copy(), None
        from scipy.optimize import least_squares
        if hasattr(self.plant, "steady_input"):      # explicit inverse of the map
            return self.plant.steady_input(r_next), None
        key = tuple(np.round(r_next, 12))
        if key not in self._cache:
            P = self.plant
            # the best point of a 9-per-input grid, then least squares from it
            axes = [np.linspace(lo, hi, 9) for lo, hi in zip(P.u_min, P.u_max)]
            grid = np.stack(np.meshgrid(*axes, indexing="ij"), -1).reshape(-1, P.m)
            err = [np.sum((P.steady_state(u) - r_next) ** 2) for u in grid]
            x0 = grid[int(np.argmin(err))]
            sol = least_squares(lambda u: P.steady_state(u) - r_next, x0,
                                bounds=(P.u_min, P.u_max))
            self._cache[key] = sol.x
        return self._cache[key].copy(), None


class ExactPredictor:
    """The true plant equations run ``N`` samples ahead from the anchor's state, with
    sensitivities along the solver's block directions by forward differences."""

    directional = True

    def __init__(self, plant, x, d_f):
        self.plant, self.x, self.d_f = plant, x, d_f

    def _run(self, X, U):
        """Outputs (B, N, p) of states X (B, nx) under inputs U (B, N, m)."""
        P = self.plant
        B, N, _ = U.shape
        out = np.empty((B, N, P.p))
        for k in range(N):
            X = P.step(X, U[:, k])
            out[:, k] = P.output(X)
        return out

    def predict(self, U, sensitivities=False):
        return self._run(self.x[None, :], U[None])[0]

    def predict_directional(self, U, K):
        """``Y`` (N, p) and ``dY/dV`` (N p, B m) with ``U = K V`` (move blocking)."""
        N, m = U.shape
        nd = K.shape[1]
        h = 1e-6 * (self.plant.u_max - self.plant.u_min)
        Us = np.repeat(U[None], nd + 1, axis=0)
        steps = np.empty(nd)
        for j in range(nd):
            col = K[:, j].reshape(N, m)
            i = j % m
            sgn = 1.0 if np.all(U[col > 0] + h[i] <= self.plant.u_max[i]) else -1.0
            steps[j] = sgn * h[i]
            Us[j + 1] = U + steps[j] * col
        X = np.repeat(self.x[None, :], nd + 1, axis=0)
        Y = self._run(X, Us)
        J = ((Y[1:] - Y[0][None]) / steps[:, None, None]).reshape(nd, -1).T
        return Y[0], J


class ExactMPC:
    """The exact-model predictive anchor (module doc)."""

    def __init__(self, plant, N, w, y_range, alpha=0.1, max_iter=4):
        from umodel.control.horizon import HorizonOptions, HorizonSolver
        self.plant = plant
        self.solver = HorizonSolver(plant.u_min, plant.u_max,
                                    HorizonOptions(N, w, max_iter=max_iter))
        self.N, self.alpha = N, alpha
        self.y_range = y_range
        self.x = plant.initial_state()
        self.u_prev = plant.rest_input()
        self.d_f = np.zeros(plant.p)
        self._preview = None
        # the exact steady-state input of the last previewed level: one of the starts
        self._ss = SteadyStateAnchor(plant, None, None)

    preview_length = property(lambda self: self.N)

    def set_preview(self, r):
        self._preview = np.asarray(r, float)

    def step(self, y, r_next):
        P = self.plant
        self.d_f = self.d_f + self.alpha * ((y - P.output(self.x)) - self.d_f)
        r = self._preview if self._preview is not None else np.tile(r_next, (self.N, 1))
        pred = ExactPredictor(P, self.x, self.d_f)
        res = self.solver.solve(pred, r - self.d_f, self.u_prev, self.y_range,
                                seed=self._ss.step(None, r[-1])[0])
        u = res.u
        self.x = P.step(self.x, u)
        self.u_prev = u
        return u.copy(), None


# -------------------------------------------------------------- controllers
def imc_config(plant, name, setup):
    from umodel.config.run import default_imc
    from umodel.control.horizon import HorizonOptions
    from umodel.control.supervisor import SupervisorOptions
    cfg = default_imc(plant)
    if name in ("supervisor", "all"):
        cfg = replace(cfg, supervisor=SupervisorOptions(enabled=True))
    if name == "no-supervisor":
        cfg = replace(cfg, supervisor=SupervisorOptions(enabled=False))
    if name == "handover-limits":
        cfg = replace(cfg, supervisor=SupervisorOptions(handover_unreachable=False,
                                                        handover_lags=0))
    if name == "no-growth":
        cfg = replace(cfg, supervisor=SupervisorOptions(handover_lags=0))
    if name == "held-off":
        cfg = replace(cfg, supervisor=SupervisorOptions(handover_held=False))
    if name in ("structure", "all"):
        cfg = replace(cfg, structure="select")
    if name in ("horizon", "horizon-lags4", "all"):
        cfg = replace(cfg, horizon=HorizonOptions(setup["N"], setup["w"]))
    if name == "horizon-lags4":
        cfg = replace(cfg, a0=replace(cfg.a0, output_lags=4, input_lags=2))
    if name in ("coincidence", "robust"):
        cfg = replace(cfg, inverse="coincidence")
    if name == "robust":
        cfg = replace(cfg, supervisor=SupervisorOptions(enabled=True))
    return cfg


def make_controller(plant, name, setup, reference, inputs, seed, pid_gains=None):
    from umodel.config.run import start_up_length
    from umodel.control import UModelIMC
    from umodel.control.pid import PIDController
    from umodel.model import UModel
    if name in ("pid", "pid-noisy"):
        return PIDController(pid_gains, plant.u_min, plant.u_max)
    if name == "anchor-ss":
        return SteadyStateAnchor(plant, reference, inputs)
    if name == "anchor-mpc":
        y_range = np.maximum(np.ptp(reference, axis=0), 1e-9)
        return ExactMPC(plant, setup["N"], setup["w"], y_range, max_iter=3)
    cfg = imc_config(plant, name, setup)
    model = UModel(plant.p, plant.m, cfg.degree, cfg.a0)
    cfg = replace(cfg, excitation_steps=start_up_length(model, setup["hold"],
                                                        cfg.structure == "select"))
    return UModelIMC(model, cfg, plant.u_min, plant.u_max,
                     np.random.default_rng([seed, 3]), u_rest=plant.rest_input())


def gain_key(case, name):
    """The key of a plant's PID gains in ``--pid-cache``: the plant, and for
    ``pid-noisy`` the plant with " noisy"."""
    return f"{case} noisy" if name == "pid-noisy" else case


def tune(key):
    """The tuned PID of a plant (the project's baseline), once per plant; for a
    :func:`gain_key` of ``pid-noisy``, tuned on the same reference with the runs'
    measurement noise in every simulation of the tuning."""
    from umodel.config.run import tuned_pid
    from umodel.simulation import simulate
    from umodel.tuning.pid import tune_pid
    case, noisy = key.removesuffix(" noisy"), key.endswith(" noisy")
    setup = SETUP[case]
    plant = make_plant(setup["plant"])
    reference, _ = reference_for(plant, setup, 0)
    if not noisy:
        return key, tuned_pid(plant, reference, setup["hold"])
    sigma = noise_for(reference, setup["steps"], 0).std(axis=0)

    def noisy_tune(plant, tuning, warmup, decouple):
        """tuned_pid's tuning, every run of it with the noise ``v``."""
        v = np.random.default_rng([0, 4]).normal(size=tuning.shape) * sigma

        def noisy_run(plant, ctrl, reference, noise, n, warmup=0, record_parameters=False):
            return simulate(plant, ctrl, reference, v[:n], n, warmup=warmup,
                            record_parameters=record_parameters)
        return tune_pid(plant, tuning, warmup=warmup, decouple=decouple,
                        simulate_fn=noisy_run)
    return key, tuned_pid(plant, reference, setup["hold"], tune=noisy_tune)


ANCHORS = ("anchor-ss", "anchor-mpc")
#: the version of a row's fields and metrics (part of the anchor cache key)
ROW_VERSION = 1


def anchor_key(case, seed):
    """The cache key of an anchor row: the plant, seed and setup, and a hash of the
    sources that compute it (so that a change of any of them recomputes)."""
    import hashlib
    import inspect
    from umodel.control import horizon
    h = hashlib.sha256()
    h.update(json.dumps([case, seed, SETUP[case], ROW_VERSION], sort_keys=True).encode())
    for src in (Path(__file__).resolve().parent / "literature_plants.py",
                Path(inspect.getfile(horizon))):
        h.update(src.read_bytes())
    for obj in (reference_for, noise_for, SteadyStateAnchor, ExactPredictor, ExactMPC):
        h.update(inspect.getsource(obj).encode())
    return h.hexdigest()[:16]


def one(job):
    """One row; an anchor's row from the cache when it is there."""
    case, name, seed, gains, opts = job
    cache = opts.get("anchor_cache")
    path = None
    if cache and name in ANCHORS:
        path = Path(cache) / f"{case}-{name}-{seed}-{anchor_key(case, seed)}.json"
        if path.exists():
            row = json.loads(path.read_text())
            row["cached"] = True
            return row
    row = one_run(case, name, seed, gains, opts.get("engine", "auto"))
    if path is not None:
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_suffix(".tmp")
        tmp.write_text(json.dumps(row, default=str))
        tmp.replace(path)
    return row


def one_run(case, name, seed, gains, engine="auto"):
    """Simulate one controller on one plant and seed; the row of the table."""
    from umodel.engine import simulate
    setup = SETUP[case]
    plant = make_plant(setup["plant"])
    reference, inputs = reference_for(plant, setup, seed)
    steps = setup["steps"]
    noise = noise_for(reference, steps, seed)
    ctrl = make_controller(plant, name, setup, reference, inputs, seed, gains)
    if name in ANCHORS or name == "default-python":
        engine = "python"
    t0 = time.perf_counter()
    res = simulate(plant, ctrl, reference, noise, steps, warmup=setup["hold"],
                   record_parameters=False, engine=engine)
    s = res.summary()
    rel = [v for v in s["relative_rmse"] if v is not None]
    return {"case": case, "controller": name, "seed": seed,
            "rel": float(max(rel)) if rel and not res.diverged else float("inf"),
            "relative_rmse": s["relative_rmse"], "diverged": s["diverged"],
            "saturated": s["u_saturated_fraction"],
            "unreachable": s["unreachable_steps"], "reexcitations": s.get("reexcitations"),
            "structure": s.get("structure"), "coincidence": s.get("coincidence"),
            "handover_at": s.get("handover_at"),
            "seconds": time.perf_counter() - t0,
            "stuck_end": stuck_at_end(res, plant)}


def stuck_at_end(res, plant, tail=200, tol=0.1):
    """Whether the run ends with an input on a limit while the error persists: the last
    ``tail`` samples all have an input on a limit and an error above ``tol`` of the
    reference range."""
    U, e = res.inputs[-tail:], np.abs(res.reference[-tail:] - res.output[-tail:])
    on = np.any((U <= plant.u_min) | (U >= plant.u_max), axis=1)
    scale = np.maximum(np.ptp(res.reference, axis=0), 1e-12)
    big = np.max(e / scale, axis=1) > tol
    return bool(np.all(on & big))


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--plants", default="all")
    ap.add_argument("--seeds", type=int, default=3)
    ap.add_argument("--controllers", default=",".join(DEFAULT_CONTROLLERS))
    ap.add_argument("--workers", type=int, default=1,
                    help="processes (1: in this process)")
    ap.add_argument("--engine", default="auto", choices=("auto", "python"),
                    help="engine of the U-model controllers (umodel.engine)")
    ap.add_argument("--anchor-cache", default=None,
                    help="folder of cached anchor rows (default "
                         "$UMODEL_CACHE_DIR/literature-anchors)")
    ap.add_argument("--no-anchor-cache", action="store_true")
    ap.add_argument("--rows", help="append every finished row to this JSON-lines file "
                                   "(and print the table of all rows in it)")
    ap.add_argument("--pid-cache", help="JSON file of tuned PID gains (read if present, "
                                        "else written)")
    ap.add_argument("--table-only", action="store_true",
                    help="print the table of the rows already in --rows, run nothing")
    a = ap.parse_args(argv)
    cases = LITERATURE if a.plants == "all" else a.plants.split(",")
    names = a.controllers.split(",")
    for c in cases:
        if c not in SETUP:
            sys.exit(f"unknown plant {c!r}; choose from {', '.join(SETUP)}")
    for n in names:
        if n not in CONTROLLERS:
            sys.exit(f"unknown controller {n!r}; choose from {', '.join(CONTROLLERS)}")
    if not a.no_anchor_cache and a.anchor_cache is None:
        from umodel._jitcache import user_cache_root
        a.anchor_cache = str(user_cache_root() / "literature-anchors")
    t0 = time.perf_counter()
    rows = []
    if not a.table_only:
        rows = run_jobs(a, cases, names)
    if a.rows and Path(a.rows).exists():
        rows = [json.loads(line) for line in Path(a.rows).read_text().splitlines() if line]
    print_table(rows, cases, names, a.seeds, time.perf_counter() - t0, a.workers)


def _progress(row, t0):
    tag = " (cached)" if row.get("cached") else f" {row['seconds']:.1f} s"
    print(f"[{time.perf_counter() - t0:7.0f} s] {row['case']} {row['controller']} seed "
          f"{row['seed']}: {row['rel']:.3f}{tag}", file=sys.stderr, flush=True)


def run_jobs(a, cases, names):
    from concurrent.futures import as_completed
    from umodel.control.pid import PIDGains
    gains = {}
    if a.pid_cache and Path(a.pid_cache).exists():
        gains = {c: PIDGains(**{k: (None if v is None else np.asarray(v) if isinstance(
            v, list) else v) for k, v in g.items()})
            for c, g in json.loads(Path(a.pid_cache).read_text()).items()}
    todo = [gain_key(c, n) for n in ("pid", "pid-noisy") if n in names for c in cases
            if gain_key(c, n) not in gains]
    if todo:
        pool = ProcessPoolExecutor(a.workers) if a.workers > 1 else None
        for c, g in (pool.map(tune, todo) if pool else map(tune, todo)):
            gains[c] = g
        if pool:
            pool.shutdown()
        if a.pid_cache:
            Path(a.pid_cache).write_text(json.dumps({c: {
                k: (v.tolist() if isinstance(v, np.ndarray) else v)
                for k, v in vars(g).items()} for c, g in gains.items()}))
    opts = {"engine": a.engine, "anchor_cache": None if a.no_anchor_cache
            else a.anchor_cache}
    # seed by seed, the cheap jobs first: a partial run still fills whole rows
    jobs = [(c, n, s, gains.get(gain_key(c, n)), opts) for s in range(a.seeds)
            for c in cases for n in names]
    jobs.sort(key=lambda j: (j[2], SETUP[j[0]]["N"] if j[1] in (
        "horizon", "horizon-lags4", "all", "anchor-mpc") else 0))
    if a.rows and Path(a.rows).exists():      # resume: skip the rows already there
        done = {(r["case"], r["controller"], r["seed"]) for r in (
            json.loads(line) for line in Path(a.rows).read_text().splitlines() if line)}
        jobs = [j for j in jobs if (j[0], j[1], j[2]) not in done]
    rows, t0 = [], time.perf_counter()
    per_seed: dict = {}

    def keep(row):
        rows.append(row)
        _progress(row, t0)
        if not row.get("cached"):
            per_seed[row["seed"]] = per_seed.get(row["seed"], 0.0) + row["seconds"]
        if a.rows:
            with open(a.rows, "a") as fh:
                fh.write(json.dumps({k: v for k, v in row.items() if k != "cached"},
                                    default=str) + "\n")

    if a.workers > 1:
        with ProcessPoolExecutor(a.workers) as ex:
            for f in as_completed([ex.submit(one, j) for j in jobs]):
                keep(f.result())
    else:
        for j in jobs:
            keep(one(j))
    for s, sec in sorted(per_seed.items()):
        print(f"seed {s}: {sec:.0f} s of simulation (rows computed, not cached)",
              file=sys.stderr)
    return rows


def print_table(rows, cases, names, seeds, took, workers):
    print(f"# literature benchmark: {len(cases)} plants x {seeds} seeds, 20 dB "
          f"({took:.0f} s, {workers} workers)\n")
    print("max relative RMSE over outputs; in brackets the ratio to anchor-mpc; "
          "rN: N re-excitations; hK: the supervisor handed over to the receding horizon "
          "at sample K; STUCK: the run ends on a limit with the error above 0.1 of the "
          "reference range\n")
    print("| plant | seed | " + " | ".join(names) + " |")
    print("|---|---:|" + "---:|" * len(names))
    for c in cases:
        for s in range(seeds):
            rr = {r["controller"]: r for r in rows if r["case"] == c and r["seed"] == s}
            if not rr:
                continue
            anc = rr.get("anchor-mpc", {}).get("rel")
            cells = []
            for n in names:
                if n not in rr:
                    cells.append("-")
                    continue
                v = rr[n]["rel"]
                cell = f"{v:.3f}"
                if anc and n != "anchor-mpc" and np.isfinite(v):
                    cell += f" ({v / anc:.1f}x)"
                if rr[n].get("reexcitations"):
                    cell += f" r{rr[n]['reexcitations']}"
                if rr[n].get("handover_at") is not None:
                    cell += f" h{rr[n]['handover_at']}"
                if rr[n].get("stuck_end"):
                    cell += " STUCK"
                cells.append(cell)
            print(f"| {c} | {s} | " + " | ".join(cells) + " |")
    print("\n| plant | " + " | ".join(f"median {n}" for n in names) + " |")
    print("|---|" + "---:|" * len(names))
    for c in cases:
        med = []
        for n in names:
            v = [r["rel"] for r in rows if r["case"] == c and r["controller"] == n]
            med.append(f"{np.median(v):.3f}" if v else "-")
        print(f"| {c} | " + " | ".join(med) + " |")
    structures = [r for r in rows if r.get("structure")]
    if structures:
        print("\nstructures chosen (controller 'structure'):\n")
        for r in sorted(structures, key=lambda r: (r["case"], r["seed"])):
            if r["controller"] == "structure":
                print(f"- {r['case']} seed {r['seed']}: {r['structure']}")


if __name__ == "__main__":
    main()
