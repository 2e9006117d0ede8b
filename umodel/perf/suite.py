"""The performance suite behind ``umodel bench [--json]``: the compiled fast path, the
plants a user brings, and the peers measured in the same run.

What is timed (all on the paper's 2x2 heat exchanger under the default adaptive IMC,
``M = 3``, RLS, the run of ``examples/heat_exchanger.toml``):

``controller_step_us_p50`` / ``_p99``
    one :class:`~umodel.fast.FastIMC` step called from Python once per sample, as a
    real-time loop calls it (the plant is stepped outside the timed region); the
    best of ``--rounds`` runs of the whole heat-exchanger run (the round of least
    median; all medians in ``controller_step_us_p50_rounds``), each round interleaved
    with the specialised kernels' run and padasip's, which are reported the same way:
    a shared machine's speed changes between processes and over time (up to 1.6x);
``closed_loop_steps_per_s``
    one whole compiled simulation (:func:`~umodel.fast.simulate_fast`);
``batch_steps_per_s``, ``batch_size``
    aggregate of independent runs (different seeds) in one compiled parallel call;
``compile_s``, ``cached_startup_s``
    first use in a fresh process with an empty cache (``UMODEL_CACHE_DIR``), then with
    the cache;
``pid_tune_s``, ``pid_tune_cached_s``
    the heat exchanger's tuned PID baseline on the compiled loop, then from its cache;
``excitation_step_in_kernel_us``, ``excitation_step_flops``, ``scalar_fma_flops_per_s``
    a start-up (RLS) step inside a compiled loop, its floating-point operations, and
    the machine's scalar multiply-add rate: the step's distance from that limit;
``horizon_step_us_p50``, ``horizon_step_python_us_p50``, ``horizon_speedup_vs_python``
    one step of the receding-horizon controller (``horizon = 30``, ``move_weight =
    0.01``, the supervisor's hand-over setting; the reference previewed) after the
    start-up, compiled (:mod:`umodel.fast.horizon`) and on the Python engine, on the
    same samples; ``horizon_gauss_newton_share`` estimates the compiled step's share
    spent past the one-step inverse (against the one-step controller's step in a
    closed loop of its own, which differs from the horizon's);
``plants``
    what a user's plant costs per sample on each route (a Plant subclass, a
    continuous-time FunctionPlant, an FMU), :mod:`umodel.perf.plants`;
``specialised`` (and ``controller_step_specialised_us_p50``, ``closed_loop_specialised_steps_per_s``)
    the step, closed loop and batch with the kernels specialised on the heat exchanger's
    shape (``FastIMC(..., specialise=True)``, :mod:`umodel.fast.specialise`: the same
    numbers bit for bit, a compile per shape on first use);
comparisons
    the reference Python path (:func:`umodel.simulation.simulate`), the same plant and
    controller driven by python-control's ``input_output_response`` (if ``control`` is
    installed; ``speedup_vs_python_control``), python-control driving the compiled
    controller (``speedup_vs_python_control_compiled_controller``: the cost of the
    simulator loop alone), and padasip's per-sample NLMS update (if ``padasip`` is
    installed), timed in the controller's loop (between two updates the plant is
    measured and stepped with the inputs of the controller's run, as between two
    controller steps: ``controller_step_over_padasip_nlms_update``) and in a loop of
    its own updates (``padasip_nlms.tight_update_us_p50``: a warm cache, which the
    controller's step never has in a loop; ``..._over_padasip_nlms_tight_update``).
    The reference and python-control loops run twice, interleaved, and the faster run
    of each counts; the compiled closed loops are the best of three.

The machine may be shared: compare the ratios measured in one run, not absolute figures
across runs.
"""

from __future__ import annotations

import json
import os
import platform
import subprocess
import sys
import tempfile
import time

import numpy as np

__all__ = ["run_bench", "human_summary"]

_HX = {"steps": 3000, "seed": 0, "plant": {"type": "heat-exchanger", "noise_snr_db": 20},
       "reference": {"type": "reachable-steps", "hold": 300}}


def _machine() -> dict:
    import numba
    from .. import __version__
    cpu = platform.processor()
    try:
        with open("/proc/cpuinfo") as fh:
            for line in fh:
                if line.startswith("model name"):
                    cpu = line.split(":", 1)[1].strip()
                    break
    except OSError:
        pass
    out = {"umodel": __version__, "python": platform.python_version(),
           "numpy": np.__version__, "numba": numba.__version__, "cpu": cpu,
           "cores": os.cpu_count(), "numba_threads": numba.get_num_threads(),
           "platform": platform.platform()}
    try:
        out["load_average_1min"] = os.getloadavg()[0]
    except OSError:
        pass
    from importlib import metadata
    for mod in ("control", "padasip"):
        try:
            out[mod] = metadata.version(mod)
        except metadata.PackageNotFoundError:  # optional comparisons
            out[mod] = None
    return out


def _cfg(steps, seed=0, controller=None):
    from ..config import parse_config
    d = json.loads(json.dumps(_HX))
    d["steps"], d["seed"] = steps, seed
    if controller is not None:
        d["controller"] = controller
    return parse_config(d)


_STARTUP = """
import json, time
t0 = time.perf_counter()
from umodel.config import parse_config
from umodel import engine
import umodel.fast
import numpy as np
t1 = time.perf_counter()
d = json.loads({cfg!r})
cfg = parse_config(d)
engine.run(cfg, "fast")
t2 = time.perf_counter()
engine.run_many([cfg, cfg.with_overrides(seed=1)], "fast")
t3 = time.perf_counter()
print(json.dumps({{"import_s": t1 - t0, "single_s": t2 - t1, "batch_s": t3 - t2,
                  "total_s": t3 - t0}}))
"""


def _startup_costs() -> dict:
    """First use in fresh processes: empty numba cache (compile), then warm cache."""
    d = json.loads(json.dumps(_HX))
    d["steps"] = 200
    script = _STARTUP.format(cfg=json.dumps(d))
    out = {}
    with tempfile.TemporaryDirectory() as cache:
        env = {k: v for k, v in os.environ.items() if k != "NUMBA_CACHE_DIR"}
        env["UMODEL_CACHE_DIR"] = cache
        for name in ("compile", "cached"):
            r = subprocess.run([sys.executable, "-c", script], env=env, capture_output=True,
                               text=True, timeout=600)
            if r.returncode != 0:
                out[name] = {"error": r.stderr.strip().splitlines()[-1:]}
                continue
            out[name] = json.loads(r.stdout.strip().splitlines()[-1])
    return out


def _controller_steps(steps, specialise=False, infos=(False, True)):
    """Per-sample FastIMC.step times (us) in a Python loop, info off and on: per
    ``info``, the times, the start-up's samples and the inputs applied."""
    from ..config import build
    from ..fast import FastIMC
    cfg = _cfg(steps)
    res = {}
    for info in infos:
        b = build(cfg)
        ctrl = FastIMC.from_reference(b.controller, info=info, specialise=specialise)
        plant, state = b.plant, b.plant.initial_state()
        ref, noise = b.reference, b.noise
        ctrl.step(plant.output(state) + noise[0], ref[1])   # warm (compiled, cached)
        b = build(cfg)
        ctrl = FastIMC.from_reference(b.controller, info=info, specialise=specialise)
        ts = np.empty(steps)
        inputs = []
        clock = time.perf_counter_ns
        for t in range(steps):
            y = plant.output(state) + noise[t]
            r = ref[t + 1]
            t0 = clock()
            u, _ = ctrl.step(y, r)
            ts[t] = clock() - t0
            inputs.append(u)
            state = plant.step(state, u)
        res[info] = (ts / 1e3, ctrl.n_excitation, inputs)
    return res


def _closed_loop(steps, repeat=3, specialise=False):
    from ..config import build
    from ..fast import FastIMC, simulate_fast
    cfg = _cfg(steps)
    best = np.inf
    for _ in range(repeat):
        b = build(cfg)
        ctrl = FastIMC.from_reference(b.controller, info=False, specialise=specialise)
        r = simulate_fast(b.plant, ctrl, b.reference, b.noise, cfg.steps, b.warmup,
                          record_parameters=False)
        best = min(best, r.seconds)
    return steps / best, r


HORIZON_N = 30


def _horizon_steps(steps) -> dict:
    """Per-sample step times (us) of the horizon controller after the start-up, the
    compiled one and the Python one, on the heat exchanger; each controller in its own
    closed loop (the plant stepped outside the timed region)."""
    from ..config import build
    from ..fast import FastIMC, prepare
    cfg = _cfg(steps, controller={"horizon": HORIZON_N, "move_weight": 0.01})
    prepare(("imc_step", "horizon_s"))
    out = {}
    for name in ("compiled", "python", "one-step"):
        b = build(cfg)
        ctrl = b.controller
        if name == "compiled":
            ctrl = FastIMC.from_reference(ctrl, info=False)
        elif name == "one-step":     # the same loop without the plan: the inverse's share
            ctrl = FastIMC(ctrl.model, replace_horizon(ctrl.config, 1), ctrl.u_min,
                           ctrl.u_max, ctrl.rng, u_rest=ctrl.u_prev, info=False)
        plant, state, ref, noise = b.plant, b.plant.initial_state(), b.reference, b.noise
        N = ctrl.preview_length
        ts = np.empty(steps)
        clock = time.perf_counter_ns
        for t in range(steps):
            y = plant.output(state) + noise[t]
            if N:
                rows = np.minimum(np.arange(t + 1, t + 1 + N), len(ref) - 1)
                ctrl.set_preview(ref[rows])
            t0 = clock()
            u, _ = ctrl.step(y, ref[t + 1])
            ts[t] = clock() - t0
            state = plant.step(state, u)
        out[name] = ts[ctrl.n_excitation:] / 1e3
    c, py, one = (float(np.median(out[k])) for k in ("compiled", "python", "one-step"))
    return {"horizon_N": HORIZON_N, "horizon_steps": steps,
            "horizon_step_us_p50": c,
            "horizon_step_us_p99": float(np.percentile(out["compiled"], 99)),
            "horizon_step_python_us_p50": py, "horizon_speedup_vs_python": py / c,
            "horizon_gauss_newton_share": max(0.0, 1.0 - one / c)}


def replace_horizon(config, n):
    """``config`` with ``horizon = n``."""
    from dataclasses import replace
    return replace(config, horizon=replace(config.horizon, horizon=n))


def _specialised_first_use():
    """First use, in this process, of the kernels specialised on the heat exchanger's
    shape (:mod:`umodel.fast.specialise`): the compile, or the load from the disk cache,
    of the step, the closed loop and the batch. Returns (seconds, module name)."""
    from ..config import build
    from ..fast import FastIMC, simulate_fast
    t0 = time.perf_counter()
    b = build(_cfg(20))
    ctrl = FastIMC.from_reference(b.controller, specialise=True)
    simulate_fast(b.plant, ctrl, b.reference, b.noise, 20, b.warmup)
    _specialised_batch(20, 2)
    return time.perf_counter() - t0, ctrl.kernel


def _specialised_batch(n, k):
    from ..config import build
    from ..fast import FastIMC, simulate_batch
    builds = [build(_cfg(n, seed)) for seed in range(k)]
    ctrls = [FastIMC.from_reference(x.controller, info=False, specialise=True)
             for x in builds]
    res = simulate_batch([x.plant for x in builds], ctrls, [x.reference for x in builds],
                         [x.noise for x in builds], n, [x.warmup for x in builds])
    return k * n / res[0].seconds


def _step_rounds(steps, n_features, rounds):
    """The per-sample step times, generic and specialised kernels, and padasip's NLMS
    update, in ``rounds`` interleaved rounds: a shared machine's speed changes between
    processes and over time (up to 1.6x), and interleaving puts the three figures of a
    round in the same conditions. Returns a list of rounds, each a dict of arrays (us)."""
    out = []
    for _ in range(rounds):
        rd = {}
        rd["generic"], rd["n_excitation"], inputs = _controller_steps(
            steps, infos=(False,))[False]
        rd["specialised"], _, _ = _controller_steps(steps, specialise=True,
                                                    infos=(False,))[False]
        rd["padasip"] = _padasip_nlms(n_features, inputs)
        rd["padasip_tight"] = _padasip_nlms(n_features)
        out.append(rd)
    return out


def _batch(steps, size):
    from ..engine import run_many
    cfgs = [_cfg(steps, seed) for seed in range(size)]
    run_many(cfgs[:2], "fast")                  # warm
    t0 = time.perf_counter()
    res = run_many(cfgs, "fast")
    total = time.perf_counter() - t0
    kernel = res[0].seconds
    n = sum(r.steps for r in res)
    return n / total, n / kernel


def _scalar_fma_rate(n=2_000_000):
    """The machine's scalar multiply-add rate (flop/s, two flops each): eight independent
    chains ``a = a * x + y`` in a compiled loop, without fast-math (as the kernels), so
    this is the rate the kernels' scalar arithmetic can reach at best. Best of three."""
    from .._jitcache import numba_cache
    with numba_cache():
        from numba import njit

        @njit(cache=True)
        def chains(n, x, y):
            a0 = a1 = a2 = a3 = a4 = a5 = a6 = a7 = 1.0
            for _ in range(n):
                a0 = a0 * x + y
                a1 = a1 * x + y
                a2 = a2 * x + y
                a3 = a3 * x + y
                a4 = a4 * x + y
                a5 = a5 * x + y
                a6 = a6 * x + y
                a7 = a7 * x + y
            return a0 + a1 + a2 + a3 + a4 + a5 + a6 + a7
    chains(10, 0.5, 0.5)
    best = np.inf
    for _ in range(3):
        t0 = time.perf_counter()
        chains(n, 0.999999, 1e-6)
        best = min(best, time.perf_counter() - t0)
    return 16 * n / best


def excitation_step_flops(n: int, p: int, m: int, deg: int) -> int:
    """Floating-point operations of one RLS excitation step of ``imc_step`` (counted
    from the kernel: a-priori error, ``eta``, ``|y'|``, ``P phi``, the gain, the
    parameter candidate, the ``P`` update (six a term), its trace, the filter, the
    powers, ``Theta phi``)."""
    return (p + 2 * n + p * m * deg * 4 + 2 * n * n + 2 * n + n + 2 * p * n + 6 * n * n
            + n + 3 * p + 2 * deg * m + 2 * p * n)


def _excitation_loop(steps):
    """In-kernel seconds per sample of a compiled closed loop that never leaves the
    start-up excitation (RLS update every sample, no inverse), and the plant's share
    (a PID loop on the same plant: the plant step and a few flops)."""
    from dataclasses import replace

    from ..config import build
    from ..fast import FastIMC, simulate_fast
    cfg = _cfg(steps)
    best = np.inf
    for _ in range(3):
        b = build(cfg)
        c = b.controller
        ctrl = FastIMC(c.model, replace(c.config, excitation_steps=steps + 1), c.u_min,
                       c.u_max, np.random.default_rng(0), u_rest=c.u_prev, info=False)
        r = simulate_fast(b.plant, ctrl, b.reference, b.noise, steps, 0,
                          record_parameters=False)
        best = min(best, r.seconds / steps)
    return best, c.model


def _pid_tuning(rounds=3):
    """Seconds of the heat exchanger's tuned PID baseline on the compiled loop
    (:func:`umodel.fast.tune_pid_fast`, the tuning of ``examples/heat_exchanger_pid.toml``,
    best of ``rounds`` without the cache), and of a second request (from the cache)."""
    from ..config.run import pid_tuning_reference
    from ..fast import prepare, tune_pid_fast
    plant = _cfg(10).plant
    prepare(("pid_loop",))
    reference = pid_tuning_reference(plant, 200)
    best = np.inf
    for _ in range(rounds):
        t0 = time.perf_counter()
        tune_pid_fast(plant, reference, warmup=200, cache=False)
        best = min(best, time.perf_counter() - t0)
    tune_pid_fast(plant, reference, warmup=200)
    t0 = time.perf_counter()
    tune_pid_fast(plant, reference, warmup=200)
    return best, time.perf_counter() - t0


def _reference_loop(steps):
    from ..config import build
    from ..simulation import simulate
    cfg = _cfg(steps)
    b = build(cfg)
    t0 = time.perf_counter()
    simulate(b.plant, b.controller, b.reference, b.noise, cfg.steps, b.warmup,
             record_parameters=False)
    return steps / (time.perf_counter() - t0)


def _python_control_loop(steps, compiled=False):
    """The same plant and controller driven by python-control's discrete-time simulator.

    The closed loop is one ``NonlinearIOSystem`` (dt = 1) whose state is the plant state;
    its update function measures, calls the controller once and steps the plant. The
    controller is the reference one, or with ``compiled`` its compiled twin
    (:class:`~umodel.fast.FastIMC`): then the figure is python-control's own cost of
    driving a loop.
    """
    try:
        import control as ct
    except ImportError:
        return None
    from ..config import build
    cfg = _cfg(steps)
    b = build(cfg)
    plant, ctrl, noise = b.plant, b.controller, b.noise
    if compiled:
        from ..fast import FastIMC
        ctrl = FastIMC.from_reference(ctrl, info=False)
    y_past, x_hist = plant.initial_state()
    na, nb = y_past.shape[0], x_hist.shape[0]
    calls = [0]

    def unpack(x):
        return (x[:na * plant.p].reshape(na, plant.p), x[na * plant.p:].reshape(nb, plant.m))

    def update(t, x, r, params):
        state = unpack(x)
        k = min(int(round(t)), steps - 1)
        y = plant.output(state) + noise[k]
        u, _ = ctrl.step(y, r)
        calls[0] += 1
        yp, xh = plant.step(state, u)
        return np.concatenate([yp.ravel(), xh.ravel()])

    def output(t, x, r, params):
        return plant.output(unpack(x))

    sys_ = ct.nlsys(update, output, inputs=plant.p, outputs=plant.p,
                    states=na * plant.p + nb * plant.m, dt=1, name="umodel_loop")
    T = np.arange(steps + 1, dtype=float)
    R = np.vstack([b.reference[1:steps + 1], b.reference[steps:steps + 1]]).T  # r(t+1) at t
    x0 = np.concatenate([y_past.ravel(), x_hist.ravel()])
    t0 = time.perf_counter()
    ct.input_output_response(sys_, T, R, x0)
    seconds = time.perf_counter() - t0
    return {"steps_per_s": calls[0] / seconds, "controller_calls": calls[0],
            "version": ct.__version__}


def _padasip_nlms(n_features, inputs=None, samples=20000):
    """padasip's FilterNLMS.adapt per sample (us), regressor length of the controller;
    None without padasip.

    With ``inputs`` (those of a run of :func:`_controller_steps`), one update per
    sample of that loop: between two updates the heat exchanger is measured and
    stepped with the run's inputs, so the update meets the cache the controller's step
    meets there. Without, ``samples`` updates back to back."""
    try:
        import padasip as pa
    except ImportError:
        return None
    n = samples if inputs is None else len(inputs)
    rng = np.random.default_rng(0)
    f = pa.filters.FilterNLMS(n=n_features, mu=0.5, w="zeros")
    X = rng.normal(size=(n, n_features))
    d = rng.normal(size=n)
    ts = np.empty(n)
    clock = time.perf_counter_ns
    if inputs is None:
        for k in range(n):
            t0 = clock()
            f.adapt(d[k], X[k])
            ts[k] = clock() - t0
        return ts / 1e3
    from ..config import build
    b = build(_cfg(n))
    plant, noise = b.plant, b.noise
    state = plant.initial_state()
    for k in range(n):
        plant.output(state) + noise[k]          # measured, as in the controller's loop
        t0 = clock()
        f.adapt(d[k], X[k])
        ts[k] = clock() - t0
        state = plant.step(state, inputs[k])
    return ts / 1e3


def run_bench(steps=3000, batch=32, compare_steps=None, compile_cost=True,
              step_rounds=3) -> dict:
    """All figures as one dict (the object of ``umodel bench --json``).

    The reference and python-control loops run the first ``compare_steps`` samples
    (default: all ``steps``) and are compared with the compiled loop on the same samples
    (the first ones cost more: the adaptation's transient has most of the unreachable
    targets)."""
    compare_steps = steps if compare_steps is None else compare_steps
    from ..model import UModel
    out = {"machine": _machine(),
           "note": "the machine may be shared: compare ratios within one run"}
    if compile_cost:
        sc = _startup_costs()
        out["startup"] = sc
        out["compile_s"] = sc.get("compile", {}).get("total_s")
        out["cached_startup_s"] = sc.get("cached", {}).get("total_s")
    model = UModel(2, 2, 3)
    first_s, kernels_name = _specialised_first_use()
    rounds = _step_rounds(steps, model.n_features, step_rounds)
    # the round of the least generic median gives the generic figures; likewise for the
    # specialised kernels and padasip (the best of the rounds, as timeit's minimum)
    best = {k: min(range(len(rounds)), key=lambda i: float(np.median(rounds[i][k])))
            for k in ("generic", "specialised")}
    ts = rounds[best["generic"]]["generic"]
    n_exc = rounds[0]["n_excitation"]
    out["step_rounds"] = step_rounds
    out["controller_step_us_p50"] = float(np.median(ts))
    out["controller_step_us_p99"] = float(np.percentile(ts, 99))
    out["controller_step_us_p50_excitation"] = float(np.median(ts[:n_exc]))
    out["controller_step_us_p50_closed"] = float(np.median(ts[n_exc:]))
    out["controller_step_us_mean"] = float(np.mean(ts))
    out["controller_step_us_p50_rounds"] = [float(np.median(r["generic"])) for r in rounds]
    ti, _, _ = _controller_steps(steps, infos=(True,))[True]
    out["controller_step_with_info_us_p50"] = float(np.median(ti))
    out["controller_step_with_info_us_p99"] = float(np.percentile(ti, 99))
    rate, res = _closed_loop(steps)
    out["closed_loop_steps_per_s"] = rate
    out["closed_loop_steps"] = steps
    out["closed_loop_unreachable_steps"] = int(np.sum(res.flags["unreachable"]))
    out["pid_tune_s"], out["pid_tune_cached_s"] = _pid_tuning()
    exc_s, mdl = _excitation_loop(steps)
    flops = excitation_step_flops(mdl.n_features, mdl.p, mdl.m, mdl.degree)
    fma = _scalar_fma_rate()
    out["excitation_step_in_kernel_us"] = exc_s * 1e6
    out["excitation_step_flops"] = flops
    out["scalar_fma_flops_per_s"] = fma
    out["excitation_step_at_fma_rate_us"] = flops / fma * 1e6
    out["excitation_step_over_fma_limit"] = exc_s * fma / flops
    agg, kern = _batch(steps, batch)
    out["batch_size"] = batch
    out["batch_steps_per_s"] = agg
    out["batch_kernel_steps_per_s"] = kern
    # the slow loops over the first compare_steps samples, and the fast one on the same
    fast_same = rate if compare_steps == steps else _closed_loop(compare_steps)[0]
    out["compare_steps"] = compare_steps
    out["closed_loop_steps_per_s_compare_window"] = fast_same
    # the slow loops twice, interleaved, and the faster of each (as the compiled ones)
    refs, pcs = [], []
    for _ in range(2):
        refs.append(_reference_loop(compare_steps))
        pcs.append(_python_control_loop(compare_steps))
    ref = max(refs)
    out["reference_steps_per_s"] = ref
    out["speedup_vs_reference"] = fast_same / ref
    pc = None if pcs[0] is None else max(pcs, key=lambda d: d["steps_per_s"])
    out["python_control"] = pc
    out["speedup_vs_python_control"] = None if pc is None else fast_same / pc["steps_per_s"]
    # python-control driving the compiled controller: the simulators alone compared
    pcc = _python_control_loop(steps, compiled=True)
    out["python_control_compiled_controller"] = pcc
    out["speedup_vs_python_control_compiled_controller"] = (
        None if pcc is None else rate / pcc["steps_per_s"])
    tsp = rounds[best["specialised"]]["specialised"]
    sp_rate, _ = _closed_loop(steps, specialise=True)
    sp = {"first_use_s": first_s, "step_us_p50": float(np.median(tsp)),
          "step_us_p99": float(np.percentile(tsp, 99)), "step_us_mean": float(np.mean(tsp)),
          "step_us_p50_rounds": [float(np.median(r["specialised"])) for r in rounds],
          "closed_loop_steps_per_s": sp_rate,
          "batch_kernel_steps_per_s": _specialised_batch(steps, batch),
          "kernels": kernels_name}
    out["specialised"] = sp
    out["controller_step_specialised_us_p50"] = sp["step_us_p50"]
    out["closed_loop_specialised_steps_per_s"] = sp_rate
    out["speedup_specialised_vs_python_control"] = (
        None if pc is None else sp_rate / pc["steps_per_s"]
        if compare_steps == steps else None)
    pa_rounds = [r["padasip"] for r in rounds]
    if pa_rounds[0] is None:
        pa = None
    else:
        pts = min(pa_rounds, key=lambda t: float(np.median(t)))
        tight = [r["padasip_tight"] for r in rounds]
        pa = {"update_us_p50": float(np.median(pts)),
              "update_us_p99": float(np.percentile(pts, 99)),
              "update_us_p50_rounds": [float(np.median(t)) for t in pa_rounds],
              "tight_update_us_p50": min(float(np.median(t)) for t in tight),
              "tight_update_us_p50_rounds": [float(np.median(t)) for t in tight],
              "outputs": 1}
    out["padasip_nlms"] = pa
    out.update(_horizon_steps(min(steps, 600)))
    from .plants import plant_costs
    out["plants"] = plant_costs()
    out["controller_step_over_padasip_nlms_update"] = (
        None if pa is None else out["controller_step_us_p50"] / pa["update_us_p50"])
    out["controller_step_specialised_over_padasip_nlms_update"] = (
        None if pa is None else sp["step_us_p50"] / pa["update_us_p50"])
    out["controller_step_over_padasip_nlms_tight_update"] = (
        None if pa is None else out["controller_step_us_p50"] / pa["tight_update_us_p50"])
    # the same ratios round by round (each round's three figures side by side)
    if pa is not None:
        out["controller_step_over_padasip_nlms_update_rounds"] = [
            float(np.median(r["generic"]) / np.median(r["padasip"])) for r in rounds]
        out["controller_step_specialised_over_padasip_nlms_update_rounds"] = [
            float(np.median(r["specialised"]) / np.median(r["padasip"])) for r in rounds]
    return out


def human_summary(out) -> str:
    """The figures of :func:`run_bench` as the lines ``umodel bench`` prints."""
    m = out["machine"]
    lines = [f"machine: {m['cpu']}, {m['cores']} cores, load {m.get('load_average_1min', 0):.1f}"
             f"  (numpy {m['numpy']}, numba {m['numba']}, python {m['python']})"]
    if "compile_s" in out:
        lines.append(f"compile on first use      {out['compile_s']:.1f} s  "
                     f"(cached start-up {out['cached_startup_s']:.2f} s)")
    lines += [
        f"controller step (Python)  p50 {out['controller_step_us_p50']:.2f} us  "
        f"p99 {out['controller_step_us_p99']:.1f} us  "
        f"(with StepInfo p50 {out['controller_step_with_info_us_p50']:.2f} us; best of "
        f"{out['step_rounds']} rounds: " + ", ".join(
            f"{v:.2f}" for v in out["controller_step_us_p50_rounds"]) + ")",
        f"closed loop               {out['closed_loop_steps_per_s']:.3g} steps/s "
        f"({out['closed_loop_steps']} samples, {out['closed_loop_unreachable_steps']} "
        f"unreachable)",
        f"batch of {out['batch_size']:<4d}             {out['batch_steps_per_s']:.3g} steps/s"
        f" (kernel only {out['batch_kernel_steps_per_s']:.3g})",
        f"reference Python loop     {out['reference_steps_per_s']:.3g} steps/s -> fast is "
        f"{out['speedup_vs_reference']:.0f}x (" + (
            f"all {out['compare_steps']} samples" if out['compare_steps'] ==
            out['closed_loop_steps'] else f"the first {out['compare_steps']} samples") + ")"]
    lines.append(f"excitation step in-kernel {out['excitation_step_in_kernel_us']:.2f} us "
                 f"for {out['excitation_step_flops']} flops; at the measured scalar "
                 f"multiply-add rate ({out['scalar_fma_flops_per_s']:.3g} flop/s) "
                 f"{out['excitation_step_at_fma_rate_us']:.2f} us "
                 f"({out['excitation_step_over_fma_limit']:.1f}x that limit)")
    lines.append(f"tuned PID baseline        {out['pid_tune_s']:.2f} s on the compiled loop "
                 f"(cached: {out['pid_tune_cached_s'] * 1e3:.1f} ms)")
    pc = out["python_control"]
    lines.append("python-control loop       " + (
        "not installed (pip install 'umodel[bench]')" if pc is None else
        f"{pc['steps_per_s']:.3g} steps/s -> fast is {out['speedup_vs_python_control']:.0f}x"))
    pcc = out["python_control_compiled_controller"]
    if pcc is not None:
        lines.append(f"  same, compiled controller {pcc['steps_per_s']:.3g} steps/s -> fast is "
                     f"{out['speedup_vs_python_control_compiled_controller']:.0f}x "
                     f"(python-control's own cost; all {out['closed_loop_steps']} samples)")
    sp = out.get("specialised")
    if sp is not None:
        ratio = out.get("speedup_specialised_vs_python_control")
        lines.append(
            f"specialised kernels       step p50 {sp['step_us_p50']:.2f} us, closed loop "
            f"{sp['closed_loop_steps_per_s']:.3g} steps/s"
            + ("" if ratio is None else f" ({ratio:.0f}x python-control)")
            + f", batch kernel {sp['batch_kernel_steps_per_s']:.3g} steps/s "
            f"(first use {sp['first_use_s']:.1f} s)")
    if "horizon_step_us_p50" in out:
        lines.append(f"horizon step (N = {out['horizon_N']})     p50 "
                     f"{out['horizon_step_us_p50']:.0f} us compiled, "
                     f"{out['horizon_step_python_us_p50']:.0f} us on the Python engine "
                     f"({out['horizon_speedup_vs_python']:.0f}x; "
                     f"{out['horizon_gauss_newton_share']:.0%} of it past the one-step "
                     f"inverse)")
    pa = out["padasip_nlms"]
    lines.append("padasip NLMS update       " + (
        "not installed" if pa is None else
        f"p50 {pa['update_us_p50']:.2f} us per sample in the same loop (one output); the "
        f"whole controller step is {out['controller_step_over_padasip_nlms_update']:.2f}x "
        f"that (back to back {pa['tight_update_us_p50']:.2f} us: "
        f"{out['controller_step_over_padasip_nlms_tight_update']:.2f}x)"))
    pl = out.get("plants")
    if pl is not None:
        parts = [f"{name.replace('_', ' ')} {pl[name]['us_per_step']:.1f}"
                 for name in ("python_subclass", "function_plant_ode", "fmu",
                              "fmu_one_substep", "heat_exchanger") if name in pl]
        lines.append("your plant, us per sample: " + ", ".join(parts)
                     + (f" (FMU: {pl['skipped']})" if "skipped" in pl else ""))
    lines.append(out["note"])
    return "\n".join(lines)
