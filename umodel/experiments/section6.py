"""Section 6 of the paper as experiments: the 2-DoF arm (Figs. 5-8) and the heat exchanger
(Figs. 9-10), plus the project's recommended controller on both plants.

Every experiment is a run configuration (the schema of docs/contract.md section 1), so any of
them can be written to a TOML file and changed. :func:`reproduce` runs them all, with a
progress bar, and writes into ``out``:

* ``fig5.png`` ... ``fig10.png``: the counterparts of the paper's figures;
  ``default_arm_none.png``, ``default_arm_strings.png``, ``default_hx.png``: the
  project's default controller; ``workspace.png``: target and tip paths of the arm runs;
* ``metrics.csv`` and ``metrics.md``: RMSE, IAE, overshoot and settling time per output
  and experiment (plus the arm's tip error);
* ``summary.json``: one object per experiment (``"fig5"`` ... ``"fig10"`` and the
  ``"default_*"`` runs), and ``"comparison"``, the paper's claim put to the test.

The simulator is one call, :data:`SIMULATE` (or the ``simulate_fn`` argument), so a
faster engine can be swapped in.
"""

from __future__ import annotations

import copy
import csv
import json
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..config import build, parse_config
from ..simulation import simulate as _simulate

__all__ = ["Experiment", "experiments", "EXPERIMENTS_FULL", "run_experiment", "reproduce",
           "step_metrics", "SIMULATE"]

#: the simulate function used by :func:`run_experiment` (swap for a faster engine)
SIMULATE = _simulate

#: the paper's arm controller (Section 6.1): M = 3, A_0 from a 2-in 2-out RBF network of
#: 2 neurons of width 1, LMS at 0.05, unfiltered model-error feedback, measured outputs;
#: Newton with restarts (the core default: the most robust inverse the engine has); no
#: supervisor (the paper has none)
PAPER_ARM = {"type": "umodel-imc", "estimator": "lms", "learning_rate": 0.05, "degree": 3,
             "a0": "rbf", "rbf_neurons": 2, "rbf_width": 1.0, "feedback_filter": 1.0,
             "regressor_outputs": "measured", "newton_restarts": True, "supervisor": False}
#: Section 6.2, Fig. 9: the same model structure on the heat exchanger, LMS at 0.05
PAPER_HX_LMS = dict(PAPER_ARM)
#: Section 6.2, Fig. 10: the Eq. 38 rule as printed, mu at 95% of its right-hand side
PAPER_HX_EQ38 = dict(PAPER_ARM, estimator="eq38", learning_rate=0.95)

ARM_SEED = 1
HX_SEED = 0


@dataclass(frozen=True)
class Experiment:
    """One run of the reproduction."""

    key: str
    """Name in ``summary.json`` and of the figure file (``fig5`` ...)."""
    title: str
    """Figure title: plant, load and controller."""
    controller: str
    """Short controller label for the tables."""
    config: dict = field(hash=False)
    """The run configuration (docs/contract.md section 1)."""

    @property
    def plant(self) -> str:
        return self.config["plant"]["type"]

    @property
    def load(self) -> str:
        p = self.config["plant"]
        return p.get("load", "none") if p["type"] == "robot-arm" else "none"


def _arm(load: str, controller: dict | None, steps: int) -> dict:
    cfg = {"steps": steps, "seed": ARM_SEED,
           "plant": {"type": "robot-arm", "load": load},
           "reference": {"type": "workspace-steps", "hold_s": 4.0},
           # two holds: the U-models' start-up excitation (5 s) is over for every run
           "metrics": {"warmup": 80}}
    if controller is not None:
        cfg["controller"] = copy.deepcopy(controller)
    return cfg


def _hx(controller: dict | None, steps: int) -> dict:
    cfg = {"steps": steps, "seed": HX_SEED,
           "plant": {"type": "heat-exchanger", "noise_snr_db": 20},
           "reference": {"type": "reachable-steps", "hold": 300}}
    if controller is not None:
        cfg["controller"] = copy.deepcopy(controller)
    return cfg


def experiments(quick: bool = False) -> list[Experiment]:
    """The experiments, in figure order. ``quick``: fewer samples (for tests)."""
    arm_steps = 240 if quick else 1200        # 6 or 30 targets of 4 s at dt = 0.1 s
    hx_steps = 900 if quick else 3000
    pid = {"type": "pid"}
    return [
        Experiment("fig5", "Fig. 5 - robot arm, no load: PID tuned at no load", "PID (tuned)",
                   _arm("none", pid, arm_steps)),
        Experiment("fig6", "Fig. 6 - robot arm, no load: paper's U-model IMC "
                           "(M=3, RBF A0, LMS 0.05)", "U-model (paper)",
                   _arm("none", PAPER_ARM, arm_steps)),
        Experiment("fig7", "Fig. 7 - robot arm, string load: PID tuned at no load",
                   "PID (tuned)", _arm("strings", pid, arm_steps)),
        Experiment("pid_retuned_strings", "Robot arm, string load: PID retuned with the load "
                                          "(same ITAE procedure)", "PID (retuned, load)",
                   _arm("strings", "retuned-pid", arm_steps)),
        Experiment("fig8", "Fig. 8 - robot arm, string load: paper's U-model IMC "
                           "(M=3, RBF A0, LMS 0.05)", "U-model (paper)",
                   _arm("strings", PAPER_ARM, arm_steps)),
        Experiment("fig9", "Fig. 9 - heat exchanger, 20 dB noise: U-model IMC, "
                           "constant LMS rate 0.05", "U-model LMS 0.05",
                   _hx(PAPER_HX_LMS, hx_steps)),
        Experiment("fig10", "Fig. 10 - heat exchanger, 20 dB noise: U-model IMC, "
                            "Eq. 38 adaptive rate at 95%", "U-model Eq. 38 (95%)",
                   _hx(PAPER_HX_EQ38, hx_steps)),
        Experiment("default_arm_none", "Robot arm, no load: project's default U-model IMC "
                                       "(ARX A0, M=1, RLS)", "U-model (default)",
                   _arm("none", None, arm_steps)),
        Experiment("default_arm_strings", "Robot arm, string load: project's default "
                                          "U-model IMC (ARX A0, M=1, RLS)",
                   "U-model (default)", _arm("strings", None, arm_steps)),
        Experiment("default_hx", "Heat exchanger, 20 dB noise: project's default U-model IMC",
                   "U-model (default)", _hx(None, hx_steps)),
    ]


#: the full list (for documentation and sweeps)
EXPERIMENTS_FULL = experiments(False)


def run_experiment(exp: Experiment, simulate_fn=None, engine: str | None = None,
                   notify=None):
    """Run one experiment; returns ``(result, built)``.

    ``engine`` (``"auto"``, ``"fast"``, ``"python"``; :mod:`umodel.engine`) runs it, and
    tunes a PID, on that engine; else ``simulate_fn`` (default :data:`SIMULATE`) runs
    it."""
    data = copy.deepcopy(exp.config)
    if data.get("controller") == "retuned-pid":
        data["controller"] = retuned_pid_config(data)
    cfg = parse_config(data)
    if engine is not None:
        from .. import engine as engines
        b = engines.build(cfg, engine, notify)
        simulate_fn = simulate_fn or engines.simulator(engine, notify)
    else:
        b = build(cfg)
    simulate_fn = simulate_fn or SIMULATE
    res = simulate_fn(b.plant, b.controller, b.reference, b.noise, cfg.steps, b.warmup,
                      record_parameters=False)
    return res, b


def retuned_pid_config(data: dict) -> dict:
    """``[controller]`` of a PID tuned by the same ITAE procedure on the *loaded* arm."""
    from ..tuning.arm import PID_TUNING, tune_arm_pid
    plant = parse_config(dict(data, controller={"type": "pid"})).plant
    g = tune_arm_pid(plant)
    return {"type": "pid", "kp": g.kp.tolist(), "ki": g.ki.tolist(), "kd": g.kd.tolist(),
            "derivative_filter": PID_TUNING["derivative_filter"], "decouple": False}


# ---------------------------------------------------------------- metrics
def step_metrics(reference: np.ndarray, output: np.ndarray, dt: float, warmup: int,
                 band: float = 0.05) -> dict:
    """Mean overshoot (% of the step), settling time (s, into ``band`` of the step) and
    steady-state error (``|mean(y) - r|`` over the last quarter of each hold) per output,
    over the set-point steps that start at or after ``warmup``.

    A step that never settles before the next one counts with the whole hold as its
    settling time; steps smaller than 1e-9 are skipped.
    """
    r = np.asarray(reference, float)
    y = np.asarray(output, float)
    n, p = r.shape
    change = np.flatnonzero(np.any(np.abs(np.diff(r, axis=0)) > 0, axis=1)) + 1
    starts = [int(c) for c in change if c >= warmup]
    bounds = starts + [n]
    over = [[] for _ in range(p)]
    settle = [[] for _ in range(p)]
    steady = [[] for _ in range(p)]
    for s, e in zip(bounds[:-1], bounds[1:]):
        for i in range(p):
            step = r[s, i] - r[s - 1, i]
            if abs(step) < 1e-9:
                continue
            seg = y[s:e, i]
            err = (seg - r[s, i]) * np.sign(step)
            over[i].append(max(0.0, float(np.max(err))) / abs(step) * 100.0)
            outside = np.flatnonzero(np.abs(seg - r[s, i]) > band * abs(step))
            k = 0 if outside.size == 0 else int(outside[-1]) + 1
            settle[i].append(k * dt)
            tail = seg[-max(1, len(seg) // 4):]
            steady[i].append(abs(float(np.mean(tail)) - r[s, i]))
    mean = [float(np.mean(v)) if v else None for v in over]
    ts = [float(np.mean(v)) if v else None for v in settle]
    sse = [float(np.mean(v)) if v else None for v in steady]
    return {"overshoot_pct": mean, "settling_time_s": ts, "steady_state_error": sse}


def _summary(exp: Experiment, res, b) -> dict:
    m = res.metrics
    out = {"plant": exp.plant, "controller": exp.controller, "load": exp.load,
           "title": exp.title, "steps": int(res.steps), "dt": float(res.dt),
           "warmup": int(b.warmup), "output_names": list(res.output_names),
           "rmse": m["rmse"], "relative_rmse": m["relative_rmse"],
           "max_abs_error": m["max_abs_error"], "iae": m["iae"],
           "u_saturated_fraction": m["u_saturated_fraction"],
           "diverged": bool(res.diverged), "diverged_at": res.diverged_at,
           "seconds": float(res.seconds)}
    out.update(step_metrics(res.reference, res.output, res.dt, b.warmup))
    if exp.plant == "robot-arm":
        from ..plants.kinematics import forward
        g = b.plant.geometry
        tip_r = forward(res.reference, g)[b.warmup:]
        tip_y = forward(res.output, g)[b.warmup:]
        d = np.linalg.norm(tip_r - tip_y, axis=1)
        out["tip_rmse_mm"] = float(np.sqrt(np.mean(d ** 2)) * 1000) if d.size else None
        out["tip_max_error_mm"] = float(np.max(d) * 1000) if d.size else None
        st = b.plant.params.stall_torque()
        out["stall_torque_nm"] = st.tolist()
    return out


def _comparison(s: dict) -> dict:
    """The paper's claim: U-model with load vs without, and vs the no-load-tuned PID."""
    out = {}
    for ctl, nl, ld in (("paper_umodel", "fig6", "fig8"),
                        ("default_umodel", "default_arm_none", "default_arm_strings")):
        if nl in s and ld in s:
            out[ctl] = {"rmse_no_load": s[nl]["rmse"], "rmse_strings": s[ld]["rmse"],
                        "iae_no_load": s[nl]["iae"], "iae_strings": s[ld]["iae"],
                        "pid_iae_strings": s["fig7"]["iae"] if "fig7" in s else None,
                        "pid_iae_no_load": s["fig5"]["iae"] if "fig5" in s else None,
                        "pid_rmse_strings": s["fig7"]["rmse"] if "fig7" in s else None,
                        "pid_rmse_no_load": s["fig5"]["rmse"] if "fig5" in s else None}
    return out


def _fmt(v, nd=4):
    if v is None:
        return "n/a"
    return f"{v:.{nd}g}"


def _write_tables(out: Path, summary: dict, order: list[str]):
    rows = []
    for key in order:
        s = summary[key]
        for i, name in enumerate(s["output_names"]):
            rows.append({"experiment": key, "plant": s["plant"], "load": s["load"],
                         "controller": s["controller"], "output": name,
                         "rmse": s["rmse"][i], "relative_rmse": s["relative_rmse"][i],
                         "iae": s["iae"][i], "max_abs_error": s["max_abs_error"][i],
                         "overshoot_pct": s["overshoot_pct"][i],
                         "settling_time_s": s["settling_time_s"][i],
                         "steady_state_error": s["steady_state_error"][i],
                         "tip_rmse_mm": s.get("tip_rmse_mm"),
                         "diverged": s["diverged"], "diverged_at": s.get("diverged_at")})
    with open(out / "metrics.csv", "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=list(rows[0]))
        w.writeheader()
        for r in rows:
            w.writerow({k: ("" if v is None else v) for k, v in r.items()})
    lines = ["| experiment | plant | load | controller | output | RMSE | rel. RMSE | IAE | "
             "overshoot % | settling s | steady err. | tip RMSE mm | diverged |",
             "|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        lines.append(f"| {r['experiment']} | {r['plant']} | {r['load']} | {r['controller']} | "
                     f"{r['output']} | {_fmt(r['rmse'])} | {_fmt(r['relative_rmse'], 3)} | "
                     f"{_fmt(r['iae'])} | {_fmt(r['overshoot_pct'], 3)} | "
                     f"{_fmt(r['settling_time_s'], 3)} | {_fmt(r['steady_state_error'], 3)} | "
                     f"{_fmt(r['tip_rmse_mm'], 3)} | "
                     f"{'at step ' + str(r['diverged_at']) if r['diverged'] else 'no'} |")
    comp = summary.get("comparison", {})
    if comp:
        lines += ["", "Arm, RMSE (rad) and IAE (rad s) per joint: the paper's claim put to "
                  "the test", "",
                  "| U-model | joint | RMSE no load | RMSE load | PID RMSE no load | PID RMSE "
                  "load | IAE no load | IAE load | PID IAE no load | PID IAE load |",
                  "|---|---|---|---|---|---|---|---|---|---|"]
        for ctl, c in comp.items():
            for i in range(2):
                lines.append(
                    f"| {ctl} | {i + 1} | {_fmt(c['rmse_no_load'][i])} | "
                    f"{_fmt(c['rmse_strings'][i])} | {_fmt(c['pid_rmse_no_load'][i])} | "
                    f"{_fmt(c['pid_rmse_strings'][i])} | {_fmt(c['iae_no_load'][i])} | "
                    f"{_fmt(c['iae_strings'][i])} | {_fmt(c['pid_iae_no_load'][i])} | "
                    f"{_fmt(c['pid_iae_strings'][i])} |")
    (out / "metrics.md").write_text("\n".join(lines) + "\n")


def reproduce(out: str | Path = "reproduce-out", quick: bool = False, progress: bool = True,
              simulate_fn=None, engine: str | None = None, notify=None) -> dict:
    """Run every experiment and write figures, tables and ``summary.json`` into ``out``
    (on ``engine`` if given, see :func:`run_experiment`)."""
    from tqdm import tqdm

    from .figures import tracking_plot, workspace_figure
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    exps = experiments(quick)
    summary, arm_runs = {}, []
    t0 = time.perf_counter()
    bar = tqdm(exps, desc="reproduce", unit="run", disable=not progress, leave=True)
    for exp in bar:
        bar.set_postfix_str(exp.key)
        res, b = run_experiment(exp, simulate_fn, engine, notify)
        summary[exp.key] = _summary(exp, res, b)
        tracking_plot(res, exp.title, out / f"{exp.key}.png", warmup=b.warmup)
        if exp.plant == "robot-arm":
            arm_runs.append((exp, res, b))
    bar.close()
    workspace_figure(arm_runs, out / "workspace.png")
    summary["comparison"] = _comparison(summary)
    summary["meta"] = {"quick": bool(quick), "seconds": time.perf_counter() - t0}
    _write_tables(out, summary, [e.key for e in exps])
    from ..simulation.export import to_jsonable
    (out / "summary.json").write_text(json.dumps(to_jsonable(summary), indent=2,
                                                 allow_nan=False) + "\n")
    return summary
