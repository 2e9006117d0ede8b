"""FMUs as plants (umodel.plants.fmu, umodel.config.fmu_plant).

The FMU under test is built from source once per session: ``examples/fmu/quadtank.c``
(Johansson's quadruple-tank process, IEEE Trans. Control Systems Technology 8(3):456-465,
2000, Eq. (1)) compiled against the FMI 2.0 headers FMPy ships. Its Python twin
``examples/fmu/twin.py`` performs the same floating-point operations, so the two must give
the same runs bit for bit; the model itself is checked against Johansson's steady-state
equations (Eq. (1) with zero derivatives, solved by hand below) and against scipy's
adaptive ODE solver.
"""

from __future__ import annotations

import gc
import importlib.util
import os
import shutil
import subprocess
import sys
import zipfile
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

import umodel
from umodel.config.schema import Table
from umodel.errors import ConfigError, ParameterError, UModelError

REPO = Path(__file__).resolve().parent.parent
EXAMPLE = REPO / "examples" / "fmu"


def _load(name: str):
    spec = importlib.util.spec_from_file_location(f"_umodel_example_{name}",
                                                  EXAMPLE / f"{name}.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


twin = _load("twin")
QuadrupleTank = twin.QuadrupleTank


@pytest.fixture(scope="session")
def tank_fmu(tmp_path_factory) -> Path:
    """``tank.fmu`` built from ``examples/fmu/quadtank.c`` (once per session)."""
    pytest.importorskip("fmpy")
    if not (shutil.which("cc") or shutil.which("gcc")):
        pytest.skip("no C compiler to build the test FMU")
    return _load("build_fmu").build_fmu(tmp_path_factory.mktemp("fmu") / "tank.fmu")


def fmu_plant(path, **kw):
    from umodel.plants.fmu import FMUPlant
    args = dict(inputs=["v1", "v2"], outputs=["h1", "h2"], u_min=[0, 0], u_max=[10, 10],
                dt=5.0)
    args.update(kw)
    return FMUPlant(path, **args)


def default_controller(plant, hold, seed=0):
    """The controller ``umodel simulate`` builds for ``plant`` (``umodel.config.run.build``)."""
    if hasattr(umodel, "default_controller"):
        return umodel.default_controller(plant, hold=hold, seed=seed)
    from umodel.config.run import default_imc, start_up_length
    from umodel.control.imc import UModelIMC
    from umodel.model import UModel
    imc = default_imc(plant)
    model = UModel(plant.p, plant.m, imc.degree, imc.a0)
    if imc.excitation_steps is None:
        imc = replace(imc, excitation_steps=start_up_length(model, hold))
    rng = np.random.default_rng(np.random.SeedSequence(seed).spawn(3)[2])
    return UModelIMC(model, imc, plant.u_min, plant.u_max, rng, u_rest=plant.rest_input())


def open_loop(plant, inputs):
    state = plant.initial_state()
    ys = []
    try:
        for u in inputs:
            ys.append(plant.output(state))
            state = plant.step(state, u)
        ys.append(plant.output(state))
    finally:
        plant.release(state)
    return np.array(ys)


def closed_form_steady_state(v1, v2, p=twin.PARAMETERS):
    """Johansson (2000) Eq. (1) with zero derivatives: each outflow a sqrt(2 g h) equals
    the tank's inflow, solved from the upper tanks down."""
    two_g = 2.0 * p["g"]
    q3 = (1 - p["gamma2"]) * p["k2"] * v2        # outflow of tank 3 = its inflow
    q4 = (1 - p["gamma1"]) * p["k1"] * v1
    h1 = ((p["gamma1"] * p["k1"] * v1 + q3) / p["a1"]) ** 2 / two_g
    h2 = ((p["gamma2"] * p["k2"] * v2 + q4) / p["a2"]) ** 2 / two_g
    return np.array([h1, h2])


# ------------------------------------------------------------------- the twin
def test_fmu_and_python_twin_give_the_same_open_loop_run(tank_fmu):
    rng = np.random.default_rng(3)
    u = rng.uniform(0.0, 10.0, (300, 2))
    u[100:140] = [0.0, 10.0]                     # at the limits, tank 1 drains
    y_fmu = open_loop(fmu_plant(tank_fmu, start={"h1": 12.0}), u)
    y_twin = open_loop(QuadrupleTank(dt=5.0, start={"h1": 12.0}), u)
    assert y_fmu[0].tolist() == [12.0, 0.0]
    assert np.ptp(y_fmu, axis=0).min() > 5.0     # the levels move by centimetres
    np.testing.assert_array_equal(y_fmu, y_twin)


def test_fmu_integration_agrees_with_scipy(tank_fmu):
    """The FMU's fixed-step RK4 against scipy's adaptive solver, input held per sample."""
    from scipy.integrate import solve_ivp
    rng = np.random.default_rng(5)
    u = rng.uniform(1.0, 6.0, (60, 2))
    # no tank runs empty (sqrt(h) is not smooth at h = 0, where RK4 loses its order)
    h0 = {"h1": 12.0, "h2": 10.0, "h3": 2.0, "h4": 1.5}
    y = open_loop(fmu_plant(tank_fmu, start=h0), u)
    ode = QuadrupleTank()._deriv
    x = np.array(list(h0.values()))
    ref = [x[:2]]
    for uk in u:
        sol = solve_ivp(lambda t, s: ode(s, uk[0], uk[1]), (0.0, 5.0), x, method="DOP853",
                        rtol=1e-11, atol=1e-11)
        x = sol.y[:, -1]
        ref.append(x[:2])
    assert np.all(y > 0.5)
    np.testing.assert_allclose(y, np.array(ref), rtol=0, atol=1e-6)


def test_fmu_and_python_twin_give_the_same_closed_loop_run(tank_fmu):
    hold = 100
    r = umodel.signals.steps([[12.0, 12.5], [15.0, 14.0], [10.0, 11.0]], hold, 3 * hold + 1)
    plant = fmu_plant(tank_fmu, start={"h1": 12.0})
    twin_plant = QuadrupleTank(dt=5.0, start={"h1": 12.0})
    a = umodel.simulate(plant, default_controller(plant, hold), r)
    b = umodel.simulate(twin_plant, default_controller(twin_plant, hold), r)
    assert not a.diverged and a.steps == 3 * hold
    for name in ("output", "inputs", "model_output", "target"):
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name), err_msg=name)
    assert a.output_names == ("h1", "h2") and a.input_names == ("v1", "v2")
    # the loop really controls the tanks: the last level is held within 1% at the end
    np.testing.assert_allclose(a.output[-1], [10.0, 11.0], rtol=0.01)


# ------------------------------------------------------------- steady state
def test_steady_state_by_simulation_matches_johansson(tank_fmu):
    plant = fmu_plant(tank_fmu)
    y = plant.steady_state([3.0, 3.0])
    # Eq. (1) solved by hand; simulated_steady_state stops once the levels move less
    # than 1e-7 relative per 50 samples, which leaves them within 1e-4 of the fixed point
    np.testing.assert_allclose(y, closed_form_steady_state(3.0, 3.0), rtol=1e-4)
    # Johansson's Table II, setting P-: h1, h2 = 12.4, 12.7 cm at v = 3.0 V (measured on
    # the laboratory process, so 2%)
    np.testing.assert_allclose(y, [12.4, 12.7], rtol=0.02)
    np.testing.assert_array_equal(y, QuadrupleTank(dt=5.0).steady_state([3.0, 3.0]))


def test_steady_state_releases_every_instance(tank_fmu):
    plant = RecordingFMUPlant(tank_fmu)
    plant.steady_state([2.0, 4.0])
    plant.reachable_levels(np.random.default_rng(0), 2)
    assert len(plant.instances) == 3 and all(s.released for s in plant.instances)


# ---------------------------------------------------------------- freeing
class _Recording:
    def initial_state(self):
        state = super().initial_state()
        self.instances.append(state)
        return state


def RecordingFMUPlant(path, **kw):
    from umodel.plants.fmu import FMUPlant

    class Rec(_Recording, FMUPlant):
        pass

    args = dict(inputs=["v1", "v2"], outputs=["h1", "h2"], u_min=[0, 0], u_max=[10, 10],
                dt=5.0)
    args.update(kw)
    plant = Rec(path, **args)
    plant.instances = []
    return plant


class _RaisingController:
    """Gives a constant input, then raises at sample ``at``."""

    diverged = False

    def __init__(self, at):
        self.at, self.t = at, 0

    def step(self, y, r_next):
        if self.t == self.at:
            raise RuntimeError("controller failed")
        self.t += 1
        return np.array([3.0, 3.0]), None

    def reset(self):
        self.t = 0


def test_instance_is_freed_when_the_controller_raises(tank_fmu):
    plant = RecordingFMUPlant(tank_fmu)
    with pytest.raises(RuntimeError, match="controller failed"):
        umodel.simulate(plant, _RaisingController(at=10), np.full((50, 2), 10.0))
    (state,) = plant.instances
    assert state.released and state.samples == 10
    assert state.slave.component is None         # fmi2FreeInstance was called
    from umodel.plants.fmu import FMUError
    with pytest.raises(FMUError, match="released"):
        plant.step(state, np.zeros(2))


def test_instance_is_freed_after_a_normal_run(tank_fmu):
    plant = RecordingFMUPlant(tank_fmu)
    umodel.simulate(plant, _RaisingController(at=-1), np.full((21, 2), 10.0))
    (state,) = plant.instances
    assert state.released and state.samples == 20 and state.slave.component is None


def test_an_instance_nobody_released_is_freed_when_collected(tank_fmu):
    plant = fmu_plant(tank_fmu)
    state = plant.initial_state()
    slave = state.slave
    plant.step(state, np.array([1.0, 1.0]))
    del state
    gc.collect()
    assert slave.component is None


def test_runs_do_not_share_state(tank_fmu):
    plant = fmu_plant(tank_fmu)
    a, b = plant.initial_state(), plant.initial_state()
    for _ in range(5):
        plant.step(a, np.array([5.0, 5.0]))
    assert plant.output(b).tolist() == [0.0, 0.0] and plant.output(a)[0] > 0
    plant.release(a)
    plant.release(b)
    plant.release(b)                              # a second release does nothing


def test_a_failing_fmu_call_is_a_clear_error_and_frees_the_instance(tank_fmu):
    from umodel.plants.fmu import FMUError
    plant = RecordingFMUPlant(tank_fmu, start={"dt_max": -1.0})
    with pytest.raises(FMUError, match=r"fmi2ExitInitializationMode returned error: "
                                       r"dt_max must be > 0"):
        plant.initial_state()
    assert plant.instances == []                  # nothing handed out, nothing left open


def test_a_copy_of_the_plant_runs_on_its_own(tank_fmu):
    import pickle
    plant = fmu_plant(tank_fmu, start={"h1": 12.0})
    copy = pickle.loads(pickle.dumps(plant))
    u = np.full((10, 2), 4.0)
    np.testing.assert_array_equal(open_loop(copy, u), open_loop(plant, u))


# ---------------------------------------------------------- bad input, Python
@pytest.mark.parametrize("kw, where, text", [
    (dict(outputs=["h1", "h9"]), "outputs[1]", "no variable 'h9'"),
    (dict(outputs=["level"]), "outputs[0]", "its outputs: h1, h2"),
    (dict(inputs=["h1", "v2"]), "inputs[0]", "causality 'output' (continuous); an input"),
    (dict(inputs=["v1", "v1"]), "inputs[1]", "listed twice"),
    (dict(start={"h9": 1.0}), "start.h9", "no variable 'h9'"),
    (dict(start={"h1": "full"}), "start.h1", "expected a real value"),
    (dict(u_min=[0, 0, 0]), "u_min", "expected 2 numbers"),
    (dict(u_max=[10, 0]), "u_min", "u_min[1] = 0 must be < u_max[1] = 0"),
    (dict(dt=0.0), "dt", "expected a communication step > 0"),
])
def test_bad_arguments_name_the_argument(tank_fmu, kw, where, text):
    # a Python caller gets the library's error, named for the argument (umodel.config
    # puts the same name under the table: test_bad_toml_names_the_key)
    with pytest.raises(ParameterError) as info:
        fmu_plant(tank_fmu, **kw)
    assert not isinstance(info.value, ConfigError)
    assert info.value.name == f"FMUPlant.{where}" and text in str(info.value)


def _rewrite(src: Path, dst: Path, edit_xml=None, drop=None) -> Path:
    with zipfile.ZipFile(src) as zin, zipfile.ZipFile(dst, "w") as zout:
        for item in zin.infolist():
            if drop and item.filename.startswith(drop):
                continue
            data = zin.read(item)
            if item.filename == "modelDescription.xml" and edit_xml:
                data = edit_xml(data.decode()).encode()
            zout.writestr(item, data)
    return dst


@pytest.mark.parametrize("make, text", [
    (lambda src, d: d / "missing.fmu", "no FMU file at"),
    (lambda src, d: (d / "notes.fmu").write_text("not a zip") and d / "notes.fmu",
     "is not an FMU (an FMU is a ZIP archive"),
    (lambda src, d: _rewrite(src, d / "bare.fmu", drop="modelDescription.xml"),
     "is not an FMU (no modelDescription.xml)"),
    (lambda src, d: _rewrite(src, d / "v3.fmu", lambda x: x.replace(
        'fmiVersion="2.0"', 'fmiVersion="3.0"')), "is an FMI 3.0 FMU; umodel runs FMI 2.0"),
    (lambda src, d: _rewrite(src, d / "v1.fmu", lambda x: x.replace(
        'fmiVersion="2.0"', 'fmiVersion="1.0"')), "is an FMI 1.0 FMU; umodel runs FMI 2.0"),
    (lambda src, d: _rewrite(src, d / "me.fmu", lambda x: x.replace(
        "<CoSimulation", "<ModelExchange")), "is a model-exchange FMU"),
    (lambda src, d: _rewrite(src, d / "nobin.fmu", drop="binaries/"),
     "has no binary for this platform"),
])
def test_a_file_that_is_not_an_fmi2_cs_fmu_is_a_clear_error(tank_fmu, tmp_path, make, text):
    with pytest.raises(ParameterError) as info:
        fmu_plant(make(tank_fmu, tmp_path))
    assert info.value.name == "FMUPlant.path" and text in str(info.value)
    assert "\n" not in str(info.value)


def test_missing_fmpy_names_the_package_and_the_extra(monkeypatch, tmp_path):
    from umodel.plants.fmu import FMUPlant
    monkeypatch.setitem(sys.modules, "fmpy", None)     # import fmpy -> ImportError
    with pytest.raises(UModelError) as info:
        FMUPlant(tmp_path / "tank.fmu", ["v1"], ["h1"], [0], [1], 1.0)
    msg = str(info.value)
    assert "'fmpy'" in msg and "umodel[fmu]" in msg and "\n" not in msg


def test_importing_umodel_does_not_import_fmpy():
    code = ("import sys, umodel, umodel.plants, umodel.plants.fmu, umodel.config.fmu_plant; "
            "print('fmpy' in sys.modules)")
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         cwd=REPO, env=env)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "False"


# ------------------------------------------------------------------- TOML
def _example_plant_table() -> dict:
    import tomllib
    return tomllib.loads((REPO / "examples" / "fmu_tank.toml").read_text())["plant"]


def test_example_toml_plant_table(tank_fmu, tmp_path):
    from umodel.config.fmu_plant import parse_fmu_plant
    (tmp_path / "fmu").mkdir()
    shutil.copy(tank_fmu, tmp_path / "fmu" / "tank.fmu")
    data = _example_plant_table()
    plant = parse_fmu_plant(Table(data, "plant"), tmp_path)
    assert (plant.p, plant.m, plant.dt) == (2, 2, 5.0)
    assert plant.output_names == ("h1", "h2") and plant.input_names == ("v1", "v2")
    assert plant.output(plant.initial_state()).tolist() == [12.0, 0.0]   # start.h1


@pytest.mark.parametrize("edit, where, text", [
    (dict(path="nowhere/tank.fmu"), "plant.path", "no FMU file at"),
    (dict(outputs=["h7", "h2"]), "plant.outputs[0]", "no variable 'h7'"),
    (dict(inputs=["v1", 2]), "plant.inputs[1]", "expected a variable name"),
    (dict(start={"h5": 1.0}), "plant.start.h5", "no variable 'h5'"),
    (dict(start={"h1": "high"}), "plant.start.h1", "expected a number"),
    (dict(u_max=[10]), "plant.u_max", "expected a list of 2 numbers"),
    (dict(dt=-5.0), "plant.dt", "expected a number > 0"),
    (dict(solver="cvode"), "plant.solver", "unknown key"),
    # checked by FMUPlant (a ParameterError), named by the configuration layer
    (dict(inputs=["v1", "v1"]), "plant.inputs[1]", "variable 'v1' is listed twice"),
    (dict(inputs=["h1", "v2"]), "plant.inputs[0]", "causality 'output'"),
    (dict(u_max=[10, 0]), "plant.u_min", "u_min[1] = 0 must be < u_max[1] = 0"),
])
def test_bad_toml_names_the_key(tank_fmu, tmp_path, edit, where, text):
    from umodel.config.fmu_plant import parse_fmu_plant
    shutil.copy(tank_fmu, tmp_path / "tank.fmu")
    data = {**_example_plant_table(), "path": "tank.fmu", **edit}
    with pytest.raises(ConfigError) as info:
        parse_fmu_plant(Table(data, "plant"), tmp_path)
    assert info.value.path == where and text in str(info.value)


def test_bad_fmu_in_toml_names_plant_path(tank_fmu, tmp_path):
    from umodel.config.fmu_plant import parse_fmu_plant
    _rewrite(tank_fmu, tmp_path / "tank.fmu", lambda x: x.replace(
        'fmiVersion="2.0"', 'fmiVersion="3.0"'))
    data = {**_example_plant_table(), "path": "tank.fmu"}
    with pytest.raises(ConfigError, match=r"^plant\.path: .*FMI 3\.0"):
        parse_fmu_plant(Table(data, "plant"), tmp_path)


# ------------------------------------------------------------------ bench
def test_plant_overhead_benchmark_reports_each_plant(tank_fmu):
    spec = importlib.util.spec_from_file_location("_plant_overhead",
                                                  REPO / "benchmarks" / "plant_overhead.py")
    bench = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(bench)
    out = bench.plant_overhead(steps=20, repeats=2)
    for key in ("fmu", "fmu_one_substep", "python_twin"):
        assert out[key]["us_per_step"] > 0
        assert out[key]["us_per_step_median"] >= out[key]["us_per_step"]
