"""A user's own plant and controller: the Plant and Controller protocols, FunctionPlant,
python-control systems, the ``python`` plant type and data references in run files,
and results in CSV, Parquet, MAT and python-control's TimeResponseData."""

from __future__ import annotations

import io
import json
import os
import re
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest

import umodel
from umodel.config import build, load_config, parse_config
from umodel.errors import DimensionError, UnreachableError
from umodel.plants import FunctionPlant, from_control, heat_exchanger

control = pytest.importorskip("control")
ROOT = Path(__file__).resolve().parents[1]


def _cli(*args, cwd=None, env=None):
    return subprocess.run([sys.executable, "-m", "umodel", *map(str, args)],
                          capture_output=True, text=True, timeout=300, cwd=cwd, env=env)


# ------------------------------------------------------------------ protocols
def test_default_controller_is_the_cli_controller():
    """``default_controller(plant, hold, seed)`` and a run file with the same plant,
    reference and seed choose the same inputs, sample for sample."""
    cfg = load_config(ROOT / "examples" / "heat_exchanger.toml").with_overrides(steps=700)
    b = build(cfg)
    cli = umodel.run(cfg)
    ctl = umodel.default_controller(b.plant, hold=300, seed=cfg.seed)
    py = umodel.simulate(b.plant, ctl, b.reference, b.noise)
    np.testing.assert_array_equal(py.inputs, cli.inputs)
    assert py.warmup == b.warmup == 300        # the CLI's default: one hold
    assert py.tracking == cli.tracking
    # .metrics: the keys of `umodel simulate --json` (CONTRACT sections 2 and 4)
    keys = {"outputs", "inputs", "steps", "rmse", "relative_rmse", "iae", "ise",
            "max_abs_error", "u_saturated_fraction", "diverged", "seconds"}
    assert keys <= set(py.metrics) and py.metrics["outputs"] == 2 and py.metrics["steps"] == 700
    assert {k: v for k, v in py.metrics.items() if k != "seconds"} == {
        k: v for k, v in cli.summary().items() if k != "seconds"}


def test_default_controller_overrides_are_checked_as_toml_keys():
    plant = heat_exchanger()
    assert umodel.default_controller(plant, estimator="nlms").config.estimator == "nlms"
    with pytest.raises(umodel.errors.ConfigError, match="degree"):
        umodel.default_controller(plant, degree=0)
    with pytest.raises(umodel.errors.ConfigError, match="stpes|unknown key"):
        umodel.default_controller(plant, stpes=3)


def test_reset_repeats_the_run_exactly():
    """Controller protocol: ``reset`` rewinds parameters, excitation and randomness."""
    plant = heat_exchanger()
    r = umodel.signals.steps([[1.0, 0.8], [2.0, 1.7]], 200, 601)
    for ctl in (umodel.default_controller(plant, hold=200, seed=3),
                umodel.default_controller(plant, type="pid", kp=0.2, ki=0.05, kd=0.0)):
        a = umodel.simulate(plant, ctl, r)
        ctl.reset()
        b = umodel.simulate(plant, ctl, r)
        np.testing.assert_array_equal(a.inputs, b.inputs)
        assert isinstance(ctl, umodel.Controller)


class _Proportional:
    """A user's own controller: only the protocol (step, reset, diverged)."""

    def __init__(self, k):
        self.k, self.diverged, self.calls = k, False, 0

    def step(self, y, r_next):
        self.calls += 1
        return 0.5 + self.k * (np.asarray(r_next) - y), None

    def reset(self):
        self.calls = 0


def test_a_users_controller_runs_and_its_inputs_are_clipped_by_the_driver():
    plant = FunctionPlant(lambda x, u: 0.8 * x + 0.2 * u, lambda x: x, x0=[0.0],
                          u_min=[0.0], u_max=[1.0])
    ctl = _Proportional(k=100.0)                 # asks for far more than the limits
    res = umodel.simulate(plant, ctl, np.full(101, 0.7))
    assert ctl.calls == 100
    assert np.all((res.inputs >= 0.0) & (res.inputs <= 1.0))
    assert res.inputs[0, 0] == 1.0               # 0.5 + 100 * 0.7 clipped to u_max


# -------------------------------------------------------------- FunctionPlant
def test_function_plant_discrete_matches_its_recursion():
    plant = FunctionPlant(lambda x, u: np.array([0.5 * x[0] + u[0] ** 2, x[0]]),
                          lambda x: x[:1] + x[1:], x0=[1.0, 0.0], u_min=[-1], u_max=[1])
    s = plant.initial_state()
    x = np.array([1.0, 0.0])
    for u in (0.3, -0.8, 1.0):
        assert plant.output(s)[0] == pytest.approx(x[0] + x[1])
        s = plant.step(s, np.array([u]))
        x = np.array([0.5 * x[0] + u ** 2, x[0]])
    assert plant.output(s)[0] == pytest.approx(x[0] + x[1])


def test_function_plant_continuous_zoh_matches_the_exact_solution():
    """``dx/dt = -x + u`` with ``u`` held over ``dt``: ``x(dt) = e^-dt x + (1 - e^-dt) u``
    (the exact zero-order-hold solution), to the solver's tolerance."""
    plant = FunctionPlant(lambda x, u: -x + u, lambda x: x, x0=[2.0], u_min=[-5],
                          u_max=[5], dt=0.5, continuous=True)
    s = plant.step(plant.initial_state(), np.array([1.0]))
    exact = np.exp(-0.5) * 2.0 + (1 - np.exp(-0.5)) * 1.0
    assert plant.output(s)[0] == pytest.approx(exact, rel=1e-7)


def test_function_plant_errors_name_what_is_wrong():
    with pytest.raises(DimensionError, match="update"):
        FunctionPlant(lambda x, u: np.zeros(3), lambda x: x[:1], x0=[0.0, 0.0],
                      u_min=[0], u_max=[1])
    with pytest.raises(DimensionError, match="u_min"):
        FunctionPlant(lambda x, u: x, lambda x: x, x0=[0.0], u_min=[1], u_max=[0])


# ---------------------------------------------------------------- steady state
def test_steady_state_by_simulation_and_an_integrator_that_never_settles():
    lag = FunctionPlant(lambda x, u: 0.9 * x + 0.1 * np.tanh(u), lambda x: x, x0=[0.0],
                        u_min=[-2], u_max=[2])
    assert lag.steady_state([1.0])[0] == pytest.approx(np.tanh(1.0), rel=1e-6)
    integ = FunctionPlant(lambda x, u: x + u, lambda x: x, x0=[0.0], u_min=[0.1],
                          u_max=[1])
    with pytest.raises(UnreachableError, match="did not settle"):
        integ.steady_state([0.5])
    # without a run's reference to tune on, the PID tuner says why it cannot tune
    from umodel.config.run import tuned_pid
    with pytest.raises(UnreachableError, match="cannot tune the PID"):
        tuned_pid(integ, None, 100)


def test_reachable_steps_and_the_tuned_pid_work_on_a_function_plant():
    plant = FunctionPlant(lambda x, u: 0.8 * x + 0.2 * (u + 0.5 * u ** 3), lambda x: x,
                          x0=[0.0], u_min=[-1], u_max=[1])
    r = umodel.signals.reachable_steps(plant, 60, 361, np.random.default_rng(1))
    ctl = umodel.default_controller(plant, hold=60, type="pid")
    res = umodel.simulate(plant, ctl, r)
    assert res.metrics["relative_rmse"][0] < 0.5 and not res.diverged


def test_tuning_on_the_python_engine_says_how_many_runs_and_counts_them(tmp_path,
                                                                         monkeypatch):
    """A plant the kernels do not cover is tuned on the Python engine: one line saying
    how many closed-loop runs at most (the grid's 24 and Nelder-Mead's 150 evaluations,
    umodel.tuning.pid), and the progress callback sees every run, in order."""
    from umodel.engine import pid_tuner
    from umodel.tuning import cache
    monkeypatch.setenv("UMODEL_CACHE_DIR", str(tmp_path))          # not tuned before
    monkeypatch.setattr(cache, "MEMORY", {})
    from umodel.tuning.pid import GRID_POINTS, tune_pid
    plant = FunctionPlant(lambda x, u: 0.8 * x + 0.2 * (u + 0.5 * u ** 3), lambda x: x,
                          x0=[0.0], u_min=[-1], u_max=[1])
    r = np.repeat([[0.0], [0.5], [-0.3]], 20, axis=0)
    seen = []
    tune_pid(plant, r, max_evals=20, progress=lambda k, n: seen.append((k, n)))
    ks = [k for k, _ in seen]
    total = GRID_POINTS + 20
    assert all(n == total for _, n in seen) and len(seen) > GRID_POINTS
    assert ks[:GRID_POINTS] == list(range(1, GRID_POINTS + 1))   # the grid, one by one
    assert ks == sorted(ks) and ks[-1] <= total   # then Nelder-Mead, never past the total
    notes = []
    pid_tuner("auto", notes.append)(plant, r, max_evals=20)
    assert any(f"up to {GRID_POINTS + 20} closed-loop runs of 59 samples" in n
               for n in notes), notes


def test_a_python_plant_s_tuning_is_kept_by_its_response(tmp_path, monkeypatch):
    """The gains tuned on a plant without a compiled form are kept under its response to
    a fixed probe (umodel.tuning.cache): the same plant built again is not tuned twice (in
    memory, then from disk as in a new process); a changed gain is tuned anew; a plant
    that fails on the probe is tuned (and fails there) rather than cached."""
    from umodel.engine import pid_tuner
    from umodel.tuning import cache
    from umodel.tuning import pid as tuning_pid
    monkeypatch.setenv("UMODEL_CACHE_DIR", str(tmp_path))
    monkeypatch.setattr(cache, "MEMORY", {})
    real, calls = tuning_pid.tune_pid, []

    def counted(*a, **k):
        calls.append(a[0])
        return real(*a, **k)
    monkeypatch.setattr(tuning_pid, "tune_pid", counted)

    def lag(gain):
        return FunctionPlant(lambda x, u: 0.8 * x + gain * (u + 0.5 * u ** 3), lambda x: x,
                             x0=[0.0], u_min=[-1], u_max=[1])
    r = np.repeat([[0.0], [0.5], [-0.3]], 20, axis=0)
    for engine_name in ("python", "auto"):
        tune = pid_tuner(engine_name)
        first = tune(lag(0.2), r, max_evals=10)
        assert len(calls) == 1
        again = tune(lag(0.2), r, max_evals=10)                  # a new object, same plant
        monkeypatch.setattr(cache, "MEMORY", {})
        from_disk = tune(lag(0.2), r, max_evals=10)
        assert len(calls) == 1 and list((tmp_path / "pid").glob("*.json"))
        for g in (again, from_disk):
            assert np.array_equal(g.kp, first.kp) and np.array_equal(g.ki, first.ki)
        tune(lag(0.25), r, max_evals=10)                          # another plant: tuned
        assert len(calls) == 2
        calls.clear()
        monkeypatch.setattr(cache, "MEMORY", {})
        for f in (tmp_path / "pid").glob("*.json"):
            f.unlink()

    def fails(x, u):                      # a valve that jams open (the probe reaches it)
        if u[0] > 0.5:
            raise RuntimeError("valve jammed")
        return 0.8 * x + 0.2 * u
    broken = FunctionPlant(fails, lambda x: x, x0=[0.0], u_min=[-1], u_max=[1])
    assert cache.response_fingerprint(broken, 59) is None
    with pytest.raises(Exception, match="valve jammed"):
        pid_tuner("python")(broken, r, max_evals=10)
    assert calls and not list((tmp_path / "pid").glob("*.json"))


# ------------------------------------------------------------- python-control
def _zoh_reference(sys, x0, U, dt):
    """python-control's own ``input_output_response``, one sample at a time with the
    input held (a zero-order hold), from the state the last sample ended in."""
    x, ys = np.asarray(x0, float), []
    for u in U:
        resp = control.input_output_response(
            sys, [0.0, dt], np.column_stack([u, u]), x, return_states=True,
            solve_ivp_kwargs={"rtol": 1e-11, "atol": 1e-12})
        ys.append(resp.outputs[:, 0] if resp.outputs.ndim > 1 else np.atleast_1d(
            resp.outputs[0]))
        x = resp.states[:, -1]
    return np.array(ys)


def test_from_control_nonlinear_matches_input_output_response():
    def upd(t, x, u, params):
        return np.array([-params["a"] * np.sqrt(max(x[0], 0.0)) + u[0],
                         x[0] - x[1]])

    sys = control.nlsys(upd, lambda t, x, u, p: x[1:], states=2, inputs=1, outputs=1,
                        params={"a": 0.5})
    plant = from_control(sys, [0.0], [1.0], dt=0.5, x0=[1.0, 0.2])
    U = np.random.default_rng(0).uniform(0, 1, (12, 1))
    s, ys = plant.initial_state(), []
    for u in U:
        ys.append(plant.output(s))
        s = plant.step(s, u)
    ref = _zoh_reference(sys, [1.0, 0.2], U, 0.5)
    np.testing.assert_allclose(np.array(ys), ref, rtol=1e-6, atol=1e-8)


def test_from_control_continuous_linear_matches_input_output_response():
    sys = control.ss([[-0.5, 1.0], [0.0, -2.0]], [[0.0], [1.0]], [[1.0, 0.0]], 0)
    plant = from_control(sys, [-1.0], [1.0], dt=0.2, x0=[0.3, -0.1])
    U = np.random.default_rng(1).uniform(-1, 1, (15, 1))
    s, ys = plant.initial_state(), []
    for u in U:
        ys.append(plant.output(s))
        s = plant.step(s, u)
    np.testing.assert_allclose(np.array(ys), _zoh_reference(sys, [0.3, -0.1], U, 0.2),
                               rtol=1e-7, atol=1e-9)


def test_from_control_discrete_and_transfer_function():
    G = control.tf([0.5], [1.0, -0.5], dt=1.0)        # y(t+1) = 0.5 y + 0.5 u: gain 1
    plant = from_control(G, [0.0], [2.0])
    assert plant.dt == 1.0
    U = np.linspace(0, 2, 10)
    resp = control.forced_response(G, np.arange(10), U, 0.0)
    s, ys = plant.initial_state(), []
    for u in U:
        ys.append(plant.output(s)[0])
        s = plant.step(s, np.array([u]))
    np.testing.assert_allclose(ys, resp.outputs, atol=1e-12)
    assert plant.steady_state([1.5])[0] == pytest.approx(1.5)
    with pytest.raises(DimensionError, match="dt"):
        from_control(control.tf([1.0], [1.0, 1.0]), [0], [1])       # continuous, no dt


# ------------------------------------------------------------------ results
def test_results_export_to_dataframe_mat_parquet_and_python_control(tmp_path):
    scipy_io = pytest.importorskip("scipy.io")
    pd = pytest.importorskip("pandas")
    plant = heat_exchanger()
    r = umodel.signals.steps([[1.0, 0.8], [2.0, 1.7]], 100, 301)
    res = umodel.simulate(plant, umodel.default_controller(plant, hold=100), r)
    df = res.to_dataframe()
    assert len(df) == 300 and df.index.name == "t" and "u_u1" in df
    mat = scipy_io.loadmat(res.save(tmp_path / "run.mat"))
    for k in ("t", "r", "y", "y_measured", "u", "y_model"):
        assert k in mat
    np.testing.assert_array_equal(mat["u"], res.inputs)
    assert mat["t"].shape == (300, 1)
    back = pd.read_parquet(res.save(tmp_path / "run.parquet"))
    np.testing.assert_array_equal(back["y_y1"].to_numpy(), res.output[:, 0])
    resp = res.to_control()
    assert resp.outputs.shape == (2, 300) and resp.inputs.shape == (2, 300)
    info = control.step_info(resp.outputs[0, 100:200], resp.time[100:200])
    assert np.isfinite(info["SettlingTime"])


def test_references_from_python_callables_and_1d_arrays():
    plant = FunctionPlant(lambda x, u: 0.5 * x + u, lambda x: x, x0=[0.0], u_min=[-1],
                          u_max=[1])
    ctl = _Proportional(0.0)
    res = umodel.simulate(plant, ctl, lambda t: np.sin(t), steps=50)
    np.testing.assert_allclose(res.reference[:, 0], np.sin(np.arange(50)))
    res = umodel.simulate(plant, ctl, np.linspace(0, 1, 21))
    assert res.steps == 20


# ----------------------------------------------------------- run files (TOML)
_MODULE = '''
import numpy as np
import umodel

class Tank(umodel.Plant):
    """y(t+1) = a y + b sqrt(u): a plant the project has never seen."""
    p, m = 1, 1
    u_min, u_max = np.array([0.0]), np.array([4.0])
    def __init__(self, a=0.9, b=0.2):
        self.a, self.b = a, b
    def initial_state(self):
        return np.zeros(1)
    def output(self, s):
        return s.copy()
    def step(self, s, u):
        return self.a * s + self.b * np.sqrt(np.clip(u, 0, None))

def make(a=0.9, b=0.2):
    return Tank(a, b)

def make_ss():
    import control
    return control.ss([[-0.2]], [[0.2]], [[1.0]], [[0.0]])

def not_a_plant():
    return 42

class Growing(Tank):
    """Breaks the Plant protocol: two outputs once the level passes 0.5."""
    def output(self, s):
        return np.array([s[0], s[0] ** 2]) if s[0] > 0.5 else s.copy()

def make_growing():
    return Growing()

class Bounded(Tank):
    """Says its steady-state range: y = b sqrt(u) / (1 - a) for u in [0, 4]."""
    def steady_state_range(self):
        return np.zeros(1), np.array([2 * self.b / (1 - self.a)])

def make_bounded():
    return Bounded()

class Scalar(Tank):
    """A one-output plant whose output is a plain number."""
    def output(self, s):
        return float(s[0])

def make_scalar():
    return Scalar()

class Integrating(Tank):
    """A level fed by u against a fixed outflow of 2: no steady state off u = 2."""
    def initial_state(self):
        return np.ones(1)
    def step(self, s, u):
        return s + 0.1 * (u - 2.0)

def make_integrating():
    return Integrating()

def make_kw(**kw):
    return Tank(**kw)

class Raising(Tank):
    """Refuses a level above 0.5, as a plant with a safety interlock would."""
    def step(self, s, u):
        if s[0] > 0.5:
            raise ValueError("level above the interlock")
        return Tank.step(self, s, u)

def make_raising():
    return Raising()
'''


@pytest.fixture()
def user_dir(tmp_path):
    d = tmp_path / "elsewhere"
    d.mkdir()
    (d / "my_tank_plants.py").write_text(_MODULE)
    return d


def _write(d, body, name="run.toml"):
    p = d / name
    p.write_text(textwrap.dedent(body))
    return p


def test_python_plant_from_the_cli_with_logs_every_loader_reads(user_dir, tmp_path):
    scipy_io = pytest.importorskip("scipy.io")
    pd = pytest.importorskip("pandas")
    cfg = _write(user_dir, """
        steps = 600
        [plant]
        type = "python"
        factory = "my_tank_plants:make"
        params = { a = 0.85 }
        noise_snr_db = 30
        [reference]
        type = "reachable-steps"
        hold = 150
    """)
    out = tmp_path / "out"
    out.mkdir()
    p = _cli("simulate", cfg, "--json", "--log", out / "run.mat", "--plot", out / "run.png",
             cwd=tmp_path)
    assert p.returncode == 0, p.stderr
    s = json.loads(p.stdout)
    assert s["outputs"] == 1 and not s["diverged"] and s["relative_rmse"][0] < 0.3
    assert (out / "run.png").stat().st_size > 10_000
    assert scipy_io.loadmat(out / "run.mat")["u"].shape == (600, 1)
    p = _cli("simulate", cfg, "--log", out / "run.parquet", cwd=tmp_path)
    assert p.returncode == 0, p.stderr
    assert len(pd.read_parquet(out / "run.parquet")) == 600
    p = _cli("simulate", cfg, "--log", out / "run.csv", cwd=tmp_path)
    assert len(pd.read_csv(out / "run.csv")) == 600


def test_python_factory_returning_a_control_system(user_dir):
    cfg = _write(user_dir, """
        steps = 300
        [plant]
        type = "python"
        factory = "my_tank_plants:make_ss"
        u_min = [0.0]
        u_max = [2.0]
        dt = 1.0
        [reference]
        type = "sine"
        offset = [1.0]
        amplitude = [0.4]
        period = 100
    """)
    c = load_config(cfg)
    res = umodel.run(c)
    assert res.warmup == umodel.build(c).controller.n_excitation    # no hold: the start-up
    assert res.metrics["relative_rmse"][0] < 0.3


@pytest.mark.parametrize("plant, key, words", [
    ('factory = "no_such_module_xyz:make"', "plant.factory", "cannot import"),
    ('factory = "my_tank_plants:nothing"', "plant.factory", "no attribute"),
    ('factory = "my_tank_plants"', "plant.factory", "module:callable"),
    ('factory = "my_tank_plants:not_a_plant"', "plant.factory", "umodel.Plant"),
    ('factory = "my_tank_plants:make"\nparams = { gain = 2 }', "plant.params", "gain"),
    ('factory = "my_tank_plants:make_kw"\nparams = { gain = 2 }', "plant.params", "gain"),
    ('factory = "my_tank_plants:make_ss"', "plant.u_min", "missing"),
    ('factory = "my_tank_plants:make_ss"\nu_min = [0]\nu_max = [1]', "plant.dt", "dt"),
])
def test_bad_python_plant_tables_exit_2_naming_the_key(user_dir, plant, key, words):
    cfg = _write(user_dir, f"""
steps = 10
[plant]
type = "python"
{plant}
[reference]
type = "steps"
levels = [[1.0]]
hold = 5
""")
    p = _cli("simulate", cfg)
    assert p.returncode == 2, p.stderr
    assert p.stderr.count("\n") == 1 and key in p.stderr and words in p.stderr
    assert "Traceback" not in p.stderr


#: the PID baseline of the integrating level, on steps between 1.5 and 2.5
_INTEGRATING_PID_RUN = """
    steps = 240
    [plant]
    type = "python"
    factory = "my_tank_plants:make_integrating"
    [reference]
    type = "steps"
    levels = [1.5, 2.5]
    hold = 60
    [controller]
    type = "pid"
"""


def test_the_pid_baseline_of_an_integrating_plant_is_tuned_on_the_run_s_reference(
        user_dir, tmp_path):
    """No steady state to step between: the tuned PID is tuned on the run's own
    reference, says so in one line, and tracks; the reference for "tracks" is the same
    plant with its input held at the rest (u = 2 holds the level where it starts)."""
    cfg = _write(user_dir, _INTEGRATING_PID_RUN)
    env = dict(os.environ, UMODEL_CACHE_DIR=str(tmp_path / "cache"))
    p = _cli("simulate", cfg, "--json", env=env)
    assert p.returncode == 0, p.stderr
    assert "tuned on the run's own reference (its first 240 samples)" in p.stderr
    assert "did not settle" in p.stderr
    s = json.loads(p.stdout)
    assert not s["diverged"]
    # relative RMSE as docs/contract.md defines it, over t >= warmup (one hold)
    r = np.array([2.5] * 60 + [1.5] * 60 + [2.5] * 60)
    held = np.sqrt(np.mean((r - 1.0) ** 2)) / np.std(r)
    assert s["relative_rmse"][0] < min(0.5, 0.5 * held), (s["relative_rmse"], held)


def test_from_python_the_pid_baseline_of_an_integrating_plant_takes_the_reference(
        user_dir, monkeypatch, tmp_path):
    """``default_controller(plant, type="pid")`` has no reference to tune on when the
    plant has no steady states: the error names the ``reference=`` to give, and with
    it the PID is tuned as ``umodel simulate`` tunes it (the same gains)."""
    monkeypatch.syspath_prepend(str(user_dir))
    monkeypatch.setenv("UMODEL_CACHE_DIR", str(tmp_path / "cache"))
    import my_tank_plants
    plant = my_tank_plants.make_integrating()
    with pytest.raises(UnreachableError, match=r"reference=r"):
        umodel.default_controller(plant, type="pid")
    with pytest.raises(umodel.errors.DimensionError, match="reference"):
        umodel.default_controller(plant, type="pid", reference=np.full((240, 2), 1.5))
    cfg = _write(user_dir, _INTEGRATING_PID_RUN)
    built = build(load_config(cfg))
    # a one-output reference may be given as a vector
    ctl = umodel.default_controller(plant, hold=60, type="pid", reference=built.reference[:, 0])
    np.testing.assert_allclose(ctl.gains.kp, built.controller.gains.kp)
    np.testing.assert_allclose(ctl.gains.ki, built.controller.gains.ki)


@pytest.mark.parametrize("engine", ["auto", "python"])
def test_a_plant_that_raises_is_one_line_naming_its_sample(user_dir, engine):
    """The plant's own exception, its type and message, and the sample where its step
    raised it: exit 1 (a failure while running), no traceback."""
    cfg = _write(user_dir, """
        steps = 300
        [plant]
        type = "python"
        factory = "my_tank_plants:make_raising"
        [reference]
        type = "steps"
        levels = [0.3, 1.0]
        hold = 100
    """)
    p = _cli("simulate", cfg, "--engine", engine)
    assert p.returncode == 1, p.stderr
    assert p.stderr.count("\n") == 1 and "Traceback" not in p.stderr
    assert "ValueError: level above the interlock" in p.stderr
    assert re.search(r"raised by the plant's step\(\) at sample \d+", p.stderr), p.stderr


@pytest.mark.parametrize("engine", ["auto", "python"])
def test_a_plant_whose_output_changes_size_is_named_with_its_sample(user_dir, run_cli, engine):
    """The first output has the right size (the factory's check passes), a later one
    does not: one line naming the plant's output and the sample, on either engine; in
    the steady-state search of 'reachable-steps', before the run, exit 2 on `plant`."""
    body = """
steps = 200
[plant]
type = "python"
factory = "my_tank_plants:make_growing"
[reference]
{ref}
"""
    cfg = _write(user_dir, body.format(ref='type = "steps"\nlevels = [[3.0]]\nhold = 50'))
    code, _, err = run_cli("simulate", cfg, "--engine", engine)
    # (a first compile of the kernels in this process may say so in a line before)
    last = err.strip().splitlines()[-1]
    assert code == 1 and "Traceback" not in err, err
    assert last.startswith("umodel simulate: failed: ") and "output at sample" in last
    assert "asks for p = 1 number" in last
    cfg = _write(user_dir, body.format(ref='type = "reachable-steps"\nhold = 50'))
    code, _, err = run_cli("simulate", cfg, "--engine", engine)
    assert code == 2 and err.count("\n") == 1, err
    assert "error: plant: " in err and "of shape (2,)" in err and "Traceback" not in err


def test_a_python_plant_with_a_steady_state_range_has_its_unreachable_levels_refused(
        user_dir):
    """docs/configuration.md, References: a user's plant that offers
    steady_state_range() gets the built-in plants' check of explicit levels (its range
    here is [0, 4], 2 b / (1 - a) with a = 0.9, b = 0.2); one without it does not."""
    from umodel.errors import ConfigError
    base = {"steps": 20, "plant": {"type": "python", "factory": "my_tank_plants:make_bounded"},
            "reference": {"type": "steps", "levels": [[1.0], [50.0]], "hold": 5}}
    with pytest.raises(ConfigError, match=r"reference\.levels\[1\]: .*50 is outside the "
                                          r"plant's steady-state range \[0, 4\]"):
        parse_config(base, base_dir=user_dir)
    parse_config({**base, "reference": {**base["reference"], "allow_unreachable": True}},
                 base_dir=user_dir)
    parse_config({**base, "plant": {"type": "python", "factory": "my_tank_plants:make"}},
                 base_dir=user_dir)


def test_file_reference_with_time_column_named_columns_and_parquet(user_dir):
    pd = pytest.importorskip("pandas")
    (user_dir / "ref.csv").write_text("t,y1\n0,0.5\n2.5,1.0\n7,0.2\n")
    base = {"steps": 10, "plant": {"type": "python", "factory": "my_tank_plants:make"},
            "reference": {"type": "file", "path": "ref.csv"}}
    cfg = parse_config(base, base_dir=user_dir)
    r = umodel.build(cfg).reference[:, 0]
    # hold: the value given at or before t = 0, 1, 2, ... (dt = 1)
    np.testing.assert_array_equal(r[:9], [0.5, 0.5, 0.5, 1.0, 1.0, 1.0, 1.0, 0.2, 0.2])
    base["reference"]["interpolation"] = "linear"
    r = umodel.build(parse_config(base, base_dir=user_dir)).reference[:, 0]
    assert r[1] == pytest.approx(0.5 + 0.5 * 1 / 2.5)
    pd.DataFrame({"y1": [0.1, 0.2, 0.3]}).to_parquet(user_dir / "ref.parquet")
    base["reference"] = {"type": "file", "path": "ref.parquet"}
    r = umodel.build(parse_config(base, base_dir=user_dir)).reference[:, 0]
    np.testing.assert_array_equal(r[:5], [0.1, 0.2, 0.3, 0.3, 0.3])   # last value held
    (user_dir / "bad.csv").write_text("a,b\n1,2\n")
    base["reference"] = {"type": "file", "path": "bad.csv"}
    with pytest.raises(umodel.errors.ConfigError, match="reference.path"):
        parse_config(base, base_dir=user_dir)


def test_multisine_has_the_asked_peak_and_periods():
    r = umodel.signals.multisine([1.0, 2.0], [0.5, 0.2], [50, 25, 10], 200)
    np.testing.assert_allclose(np.max(np.abs(r - [1.0, 2.0]), axis=0), [0.5, 0.2])
    np.testing.assert_allclose(r[:50], r[50:100], atol=1e-12)        # period 50 in all


def test_examples_run():
    """The README's and docs' example scripts run as written (shortened)."""
    for script, args in (("custom_plant.py", ["--steps", "400"]),
                         ("control_plant.py", ["--steps", "300"])):
        p = subprocess.run([sys.executable, str(ROOT / "examples" / script), *args],
                           capture_output=True, text=True, timeout=300)
        assert p.returncode == 0, p.stderr
        assert "relative_rmse" in p.stdout
    p = _cli("simulate", ROOT / "examples" / "own_plant" / "own_plant_control.toml",
             "--json", "--steps", "300")
    assert p.returncode == 0, p.stderr


def test_a_python_plant_in_a_sweep_on_local_workers(user_dir, tmp_path):
    """Sweeps take a user's plant: the factory module is found from the sweep file's
    folder in every Dask worker process, and each row equals a single run."""
    pd = pytest.importorskip("pandas")
    pytest.importorskip("dask.distributed")
    sweep = _write(user_dir, """
        [base]
        steps = 300
        [base.plant]
        type = "python"
        factory = "my_tank_plants:make"
        [base.reference]
        type = "reachable-steps"
        hold = 100
        [grid]
        seed = [0, 1]
        "plant.params.a" = [0.8, 0.9]
    """, "sweep.toml")
    out = tmp_path / "rows.parquet"
    p = _cli("sweep", sweep, "--out", out, "--workers", "2", "--no-progress", cwd=tmp_path)
    assert p.returncode == 0, p.stderr
    rows = pd.read_parquet(out)
    assert len(rows) == 4 and not rows["error"].fillna("").astype(bool).any()
    one = rows.iloc[0]
    cfg = parse_config({"steps": 300, "seed": int(one["seed"]),
                        "plant": {"type": "python", "factory": "my_tank_plants:make",
                                  "params": {"a": float(one["plant.params.a"])}},
                        "reference": {"type": "reachable-steps", "hold": 100}},
                       base_dir=user_dir)
    single = umodel.run(cfg).summary()
    assert one["rmse_0"] == pytest.approx(single["rmse"][0], rel=1e-12)


class _NarendraPlant(umodel.Plant):
    """Narendra & Parthasarathy (IEEE Trans. Neural Networks 1(1), 1990), Example 2:
    ``y(k+1) = y(k) y(k-1) (y(k) + 2.5) / (1 + y(k)^2 + y(k-1)^2) + u(k)``; the limits
    written as plain lists, as a user would."""

    p, m = 1, 1
    u_min, u_max = [-2.0], [2.0]

    def initial_state(self):
        return np.zeros(2)

    def output(self, s):
        return s[:1].copy()

    def step(self, s, u):
        y, y1 = s
        return np.array([y * y1 * (y + 2.5) / (1 + y * y + y1 * y1) + u[0], y])


def test_a_plant_from_the_literature_through_python_and_the_cli_gives_one_run(tmp_path):
    import inspect
    (tmp_path / "narendra.py").write_text("import numpy as np, umodel\n"
                                          + inspect.getsource(_NarendraPlant))
    cfg = _write(tmp_path, """
        steps = 800
        seed = 4
        [plant]
        type = "python"
        factory = "narendra:_NarendraPlant"
        noise_snr_db = 30
        [reference]
        type = "sine"
        offset = [0.5]
        amplitude = [1.0]
        period = 50
    """)
    p = _cli("simulate", cfg, "--json", "--engine", "python")
    assert p.returncode == 0, p.stderr
    cli = json.loads(p.stdout)
    p = _cli("simulate", cfg, "--json")     # the compiled controller against this plant
    assert p.returncode == 0, p.stderr
    np.testing.assert_allclose(json.loads(p.stdout)["rmse"], cli["rmse"], rtol=1e-9)
    c = load_config(cfg)
    b = build(c)
    plant = _NarendraPlant()
    ctl = umodel.default_controller(plant, seed=4)          # no hold: a sine
    res = umodel.simulate(plant, ctl, umodel.signals.sine([0.5], [1.0], 50, 801), b.noise)
    assert res.metrics["rmse"] == cli["rmse"] and not res.diverged
    assert res.warmup == ctl.n_excitation
    assert isinstance(plant.u_min, np.ndarray)             # made arrays by the driver


def test_a_users_plant_in_the_real_time_loop_on_a_virtual_clock():
    """The real-time loop drives a FunctionPlant through the in-process link on a virtual
    clock (no wall-clock verdict), applies what the simulator applies, and releases the
    plant's state when the link closes."""
    from umodel.realtime import LoopOptions, VirtualClock, run_loop
    from umodel.realtime.adapters import SimulatedHardware
    released = []

    class Tracked(FunctionPlant):
        def release(self, state):
            released.append(state)

    def make():
        return Tracked(lambda x, u: 0.8 * x + 0.2 * u ** 2, lambda x: x, x0=[0.0],
                       u_min=[0.0], u_max=[1.0])
    r = umodel.signals.steps([[0.3], [0.6]], 100, 301)
    sim = umodel.simulate(make(), umodel.default_controller(make(), hold=100), r)
    clock = VirtualClock()
    rig = SimulatedHardware(make(), clock, 100.0)
    with rig:
        res = run_loop(rig, umodel.default_controller(make(), hold=100), r,
                       LoopOptions(rate=100.0, samples=300), clock)
    assert res.samples == 300 and res.stop_reason is None
    np.testing.assert_array_equal(np.array(rig.u_applied[:299]), sim.inputs[:299])
    assert len(released) == 2          # once by simulate, once when the link closed


def test_the_compiled_controller_keeps_the_protocol_too():
    """FastIMC: ``reset`` repeats the run bit for bit, ``regressor`` is recorded, and the
    inputs are the reference controller's to rounding (tests/test_fast.py has the
    tolerances)."""
    fast = pytest.importorskip("umodel.fast")
    plant = heat_exchanger()
    r = umodel.signals.steps([[1.0, 0.8], [2.0, 1.7]], 200, 601)
    ctl = fast.FastIMC.from_reference(umodel.default_controller(plant, hold=200, seed=1))
    a = umodel.simulate(plant, ctl, r)
    ctl.reset()
    b = umodel.simulate(plant, ctl, r)
    np.testing.assert_array_equal(a.inputs, b.inputs)
    assert a.regressors is not None and isinstance(ctl, umodel.Controller)
    ref = umodel.simulate(plant, umodel.default_controller(plant, hold=200, seed=1), r)
    np.testing.assert_allclose(a.inputs, ref.inputs, atol=1e-9)


def test_a_plant_whose_output_turns_nan_mid_run_is_named_as_the_reason(tmp_path, run_cli):
    """The simulator stops where the plant's own output is not finite (closed_loop.py);
    exit status 1, and the one line says that the plant did it, at which sample, and how
    much of the run there is."""
    (tmp_path / "leaky.py").write_text(
        "import numpy as np\nfrom umodel.plants import FunctionPlant\n"
        "def make():\n"
        "    return FunctionPlant(lambda x, u: np.array([np.nan if x[0] > 0.3 else "
        "0.5 * x[0] + u[0]]), lambda x: np.array([x[0]]), x0=[0.0], u_min=[0.0], "
        "u_max=[1.0])\n")
    cfg = _write(tmp_path, """
        steps = 300
        [plant]
        type = "python"
        factory = "leaky:make"
        [reference]
        type = "sine"
        offset = [0.2]
        amplitude = [0.2]
        period = 50
    """)
    status, out, err = run_cli("simulate", cfg, "--json")
    s = json.loads(out)
    assert status == 1 and s["diverged"] and s["steps_run"] < 300
    # (a process that finds the kernels not yet compiled says so first, one line)
    lines = [ln for ln in err.strip().splitlines()
             if not ln.startswith(("umodel simulate: compiling ",
                                   "umodel simulate: waiting for another umodel process"))]
    assert len(err.strip().splitlines()) - len(lines) <= 1
    assert lines == [
        f"umodel simulate: failed: the run's results are invalid (the plant's output was "
        f"not finite, or beyond the divergence bound 1e+06 x (1 + max |r|), at sample "
        f"{s['steps_run']}: the run stopped after {s['steps_run']} of 300 samples; some "
        f"metrics are not finite numbers)"]


def test_the_response_key_sees_a_change_only_a_slow_plant_s_settled_states_reach(tmp_path,
                                                                              monkeypatch):
    """Two slow plants alike except above x = 0.75, which the staircase of fast levels
    (10 samples each) never reaches from 0.5 but the tuning reference's levels, held
    (operating_inputs, up to 0.9), do: their fingerprints differ in that second part
    only, so the second plant is tuned, not given the first one's gains. A plant whose
    output is not finite on the probe is not cached."""
    from umodel.tuning import cache
    from umodel.tuning import pid as tuning_pid
    monkeypatch.setenv("UMODEL_CACHE_DIR", str(tmp_path))
    monkeypatch.setattr(cache, "MEMORY", {})
    real, calls = tuning_pid.tune_pid, []
    monkeypatch.setattr(tuning_pid, "tune_pid",
                        lambda *a, **k: calls.append(1) or real(*a, **k))

    def slow(k_high):
        return FunctionPlant(lambda x, u: x + np.where(x > 0.75, k_high, 0.02) * (u - x),
                             lambda x: x, x0=[0.5], u_min=[0.0], u_max=[1.0])
    r = np.repeat([[0.5], [0.1], [0.5], [0.9], [0.5]], 200, axis=0)
    fa, fb = cache.response_fingerprint(slow(0.02), 999), cache.response_fingerprint(
        slow(0.2), 999)
    assert fa.shape == fb.shape == (999 + 5 * (999 // 5), 1) and np.max(fa[:999]) < 0.75
    np.testing.assert_array_equal(fa[:999], fb[:999])    # the fast staircase alone: equal
    assert not np.array_equal(fa, fb)
    cache.tune_pid_cached(slow(0.02), r, max_evals=5)
    cache.tune_pid_cached(slow(0.2), r, max_evals=5)
    assert len(calls) == 2
    blows_up = FunctionPlant(lambda x, u: x * (1 + 10 * u), lambda x: x, x0=[1.0],
                             u_min=[0.0], u_max=[1.0])
    with np.errstate(over="ignore", invalid="ignore"):
        assert cache.response_fingerprint(blows_up, 999) is None


def test_a_long_python_engine_tuning_says_how_far_it_got_off_a_terminal(tmp_path,
                                                                          monkeypatch):
    """Off a terminal there is no progress bar: the tuning says, every LINE_EVERY_S, how
    many of its closed-loop runs are done (here every run, LINE_EVERY_S = 0)."""
    from umodel.tuning import cache
    from umodel.tuning.pid import GRID_POINTS
    monkeypatch.setenv("UMODEL_CACHE_DIR", str(tmp_path))
    monkeypatch.setattr(cache, "MEMORY", {})
    monkeypatch.setattr(cache, "LINE_EVERY_S", 0.0)
    monkeypatch.setattr(sys, "stderr", io.StringIO())    # not a terminal: no bar
    plant = FunctionPlant(lambda x, u: x + 0.2 * (u - x), lambda x: x, x0=[0.5],
                          u_min=[0.0], u_max=[1.0])
    r = np.repeat([[0.5], [0.2], [0.7]], 60, axis=0)
    lines = []
    cache.tune_pid_cached(plant, r, max_evals=5, notify=lines.append)
    steps = [m for m in lines if m.startswith("tuning the PID: ")]
    done = [int(m.split()[3]) for m in steps]
    assert len(steps) >= GRID_POINTS and all(f"of up to {GRID_POINTS + 5} runs" in m
                                            for m in steps)
    assert done == sorted(done) and 1 <= done[0] and done[-1] <= GRID_POINTS + 5
    # at most one line per LINE_EVERY_S: none in a tuning shorter than that
    monkeypatch.setattr(cache, "MEMORY", {})
    monkeypatch.setattr(cache, "LINE_EVERY_S", 1e9)
    lines.clear()
    cache.tune_pid_cached(plant, r, max_evals=5, notify=lines.append, cache=False)
    assert len(lines) == 1 and not lines[0].startswith("tuning the PID: ")


@pytest.mark.parametrize("engine", ["auto", "python"])
def test_a_one_output_plant_may_give_its_output_as_a_number(user_dir, run_cli, engine):
    """docs/api.md: p numbers, or one number for p = 1; the summary names a user's plant
    by its class."""
    cfg = _write(user_dir, """
        steps = 300
        [plant]
        type = "python"
        factory = "my_tank_plants:make_scalar"
        [reference]
        type = "reachable-steps"
        hold = 100
    """)
    code, out, err = run_cli("simulate", cfg, "--engine", engine)
    assert code == 0, err
    assert out.startswith("plant Scalar (1 output, 1 input), U-model IMC")


def test_the_compiled_engine_from_python_takes_umodel_simulate_s_defaults():
    """``umodel.engine.simulate`` with no ``warmup`` leaves out one hold of the reference,
    as ``umodel.simulate`` does, and computes the same figures (docs/api.md)."""
    from umodel import engine
    tank = FunctionPlant(lambda h, q: (q - 0.5 * np.sqrt(np.maximum(h, 0))) / 2,
                         lambda h: h, x0=[0.04], u_min=[0.0], u_max=[1.0], dt=1.0,
                         continuous=True)
    levels = [tank.steady_state([q]) for q in (0.6, 0.3, 0.8)]
    r = umodel.signals.steps(levels, 150, 601)
    py = umodel.simulate(tank, umodel.default_controller(tank, hold=150, seed=0), r)
    fast = engine.simulate(tank, umodel.default_controller(tank, hold=150, seed=0), r)
    assert py.warmup == fast.warmup == 150
    np.testing.assert_allclose(fast.tracking["rmse"], py.tracking["rmse"], rtol=1e-9)
