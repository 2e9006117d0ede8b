"""The state record of the kernels (umodel.fast.record) and the disk cache keyed on all
kernel files (umodel._jitcache.install_kernel_locator)."""

from __future__ import annotations

import importlib
import json
import os
import re
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from umodel.control.imc import IMCConfig
from umodel.errors import DimensionError, ParameterError
from umodel.fast import record as R
from umodel.fast.jit import KERNEL_FILES
from umodel.fast.layout import controller_dims, pack_controller
from umodel.model import A0Spec, UModel

FAST = Path(__file__).resolve().parents[1] / "umodel" / "fast"


def test_every_file_with_kernels_is_in_the_cache_key():
    """A module that defines compiled functions, or that the kernels import constants
    from, must be in KERNEL_FILES: else an edit of it is served stale from the cache."""
    files = {p.name for p in FAST.glob("*.py")}
    assert set(KERNEL_FILES) <= files
    with_kernels = {p.name for p in FAST.glob("*.py") if "@njit" in p.read_text()}
    assert with_kernels <= set(KERNEL_FILES), with_kernels - set(KERNEL_FILES)
    for name in KERNEL_FILES:                   # and every module a kernel file imports
        for mod in re.findall(r"^from \.(\w+) import", (FAST / name).read_text(), re.M):
            assert f"{mod}.py" in KERNEL_FILES, (name, mod)


def test_derived_names_are_distinct_and_follow_the_declarations():
    n_names = (len(R.CONTROLLER_INTS) + len(R.CONTROLLER_BLOCKS) + len(R.CONTROLLER_FLOATS)
               + len(R.PLANT_INTS) + len(R.PLANT_BLOCKS) + 3)         # and the three sizes
    assert len(R.INDICES) == n_names
    assert R.I_SIZE == len(R.CONTROLLER_INTS) + len(R.CONTROLLER_BLOCKS)
    assert [R.INDICES["I_" + n.upper()] for n, _ in R.CONTROLLER_INTS] == list(
        range(len(R.CONTROLLER_INTS)))
    assert sorted(R.BLOCK_SLOT.values()) == list(range(len(R.CONTROLLER_INTS), R.I_SIZE))


@pytest.mark.parametrize("p,m,deg,estimator,a0", [(2, 2, 3, "rls", "arx"),
                                                  (1, 1, 2, "nlms", "arx+rbf"),
                                                  (3, 5, 2, "lms", "constant")])
def test_packed_blocks_tile_the_state_in_declared_order(p, m, deg, estimator, a0):
    """Each block starts where the one before it ends, with the size its declaration
    gives; the state array is exactly as long as the blocks."""
    model = UModel(p, m, deg, A0Spec(kind=a0))
    cfg = IMCConfig(degree=deg, a0=model.a0, estimator=estimator)
    S, I = pack_controller(model, cfg, -np.ones(m), np.ones(m), np.random.default_rng(0))
    d = controller_dims(model, cfg)
    o = R.F_SIZE
    for name, size, _ in R.CONTROLLER_BLOCKS:
        assert I[R.BLOCK_SLOT[name]] == o, name
        o += size(d)
    assert o == S.size
    assert I[R.I_P] == p and I[R.I_M] == m and I[R.I_N] == model.n_features
    np.testing.assert_array_equal(R.block(S, I, "umin", m), -np.ones(m))
    if m > 4:                                     # no grid search past four inputs
        assert all(size(d) == 0 for name, size, _ in R.CONTROLLER_BLOCKS
                   if name.startswith("g_"))


def test_packing_errors_name_the_parameter():
    """Domain errors, not configuration errors: the configuration layer maps the
    IMCConfig field to its key path (controller.inverse)."""
    from umodel.config.keys import key_of
    model = UModel(1, 1, 2, A0Spec(kind="constant"))
    cfg = IMCConfig(degree=2, a0=model.a0, inverse="roots")
    with pytest.raises(ParameterError) as err:
        pack_controller(model, cfg, [-1.0], [1.0], np.random.default_rng(0))
    assert err.value.name == "IMCConfig.inverse" and "'roots'" in str(err.value)
    assert key_of(err.value.name) == "controller.inverse"
    ok = IMCConfig(degree=2, a0=model.a0)
    with pytest.raises(DimensionError, match="expected 1 limits"):
        pack_controller(model, ok, [-1.0, -1.0], [1.0, 1.0], np.random.default_rng(0))


def test_cache_stamp_covers_every_kernel_file(tmp_path):
    """The kernels' cache stamp is a digest of all kernel files: it changes with any."""
    from umodel._jitcache import sources_stamp
    from umodel.fast import kernels as K
    locator = K.imc_step._cache._impl.locator
    assert locator.get_source_stamp() == sources_stamp(
        [str(FAST / f) for f in sorted(KERNEL_FILES)])
    a, b = tmp_path / "a.py", tmp_path / "b.py"
    a.write_text("x = 1\n")
    b.write_text("y = 2\n")
    before = sources_stamp([str(a), str(b)])
    b.write_text("y = 3\n")
    os.utime(b, ns=(1, 1))
    assert sources_stamp([str(a), str(b)]) != before


_LOAD = """
import json
import numpy as np
from umodel.fast.plant import plant_output
from umodel.fast.layout import pack_plant
from umodel.plants import HammersteinPlant
plant = HammersteinPlant(poly=np.array([[0.0, 1.0]]), a=np.array([[[0.5]]]),
                         b=np.array([[[1.0]]]), u_min=np.array([-1.0]),
                         u_max=np.array([1.0]))
PS, PI = pack_plant(plant)
y = np.zeros(1)
plant_output(PS, PI, y)
st = plant_output.stats
print(json.dumps({"hits": sum(st.cache_hits.values()),
                  "misses": sum(st.cache_misses.values())}))
"""


def test_a_second_process_loads_the_kernels_from_the_disk_cache(tmp_path):
    """Compiled once, loaded by the next process (through the kernels' own locator)."""
    env = {k: v for k, v in os.environ.items() if k not in ("NUMBA_CACHE_DIR",
                                                            "NUMBA_DISABLE_JIT")}
    env["UMODEL_CACHE_DIR"] = str(tmp_path)
    runs = []
    for _ in range(2):
        r = subprocess.run([sys.executable, "-c", _LOAD], env=env, capture_output=True,
                           text=True, timeout=300)
        assert r.returncode == 0, r.stderr
        runs.append(json.loads(r.stdout.strip().splitlines()[-1]))
    assert runs[0] == {"hits": 0, "misses": 1}
    assert runs[1] == {"hits": 1, "misses": 0}
    assert list((tmp_path / "numba").rglob("plant.plant_output-*.nbi"))


def test_the_arm_tuning_loop_is_cached_on_the_arm_kernels_too():
    """The compiled PID loop of the arm's tuner calls the arm's dynamics kernels, so its
    disk cache entry must be keyed on ``plants/arm_dynamics.py`` as well as its own file:
    an edit of the dynamics then recompiles the loop instead of serving it stale."""
    pytest.importorskip("numba")
    from umodel.plants import arm_dynamics
    from umodel.tuning import arm as tuning_arm
    loops = [v for v in vars(tuning_arm).values()
             if hasattr(v, "_cache") and getattr(v, "py_func", None) is not None
             and v.py_func.__module__ == tuning_arm.__name__]
    assert loops
    for disp in loops:
        locator = disp._cache._impl.locator
        paths = getattr(type(locator), "umodel_paths", ())
        assert os.path.abspath(arm_dynamics.__file__) in paths, disp
        assert os.path.abspath(tuning_arm.__file__) in paths, disp
    for disp in (arm_dynamics.arm_rk4, arm_dynamics.read_sensor):
        assert os.path.abspath(arm_dynamics.__file__) in type(
            disp._cache._impl.locator).umodel_paths


# ------------------------------------------------ a cold start on two processes
def _no_compile_lock(monkeypatch, P):
    """The compiles below are stand-ins: they take no lock (another test process may hold
    the real one while it compiles, and this one would wait and say so)."""
    from contextlib import nullcontext
    monkeypatch.setattr(P, "compile_lock", lambda notify=None: nullcontext())


def test_a_cold_start_gives_the_inverse_to_a_second_process(monkeypatch):
    """With two CPUs, :func:`umodel.fast.prepare.prepare` hands the inverse (``SIDE``)
    to a helper process, compiles the rest itself meanwhile, waits, and then loads the
    inverse (from the cache the helper filled); one line gives the longer half's
    estimate. The compiles are recorded, not run."""
    P = importlib.import_module("umodel.fast.prepare")
    done, helpers, said = [], [], []

    class Helper:
        def __init__(self, names):
            helpers.append(list(names))
            self.waited = False

        def wait(self, timeout=None):
            assert timeout == P.HELPER_TIMEOUT_S
            self.waited = True
            done.append("helper done")

        def poll(self):
            return 0 if self.waited else None

    monkeypatch.setattr(P, "is_cached", lambda name: False)
    monkeypatch.setattr(P, "compile_entry", done.append)
    monkeypatch.setattr(P, "_start_helper", Helper)
    monkeypatch.setattr(P, "_cpus", lambda: 2)
    _no_compile_lock(monkeypatch, P)
    P.prepare(("closed_loop",), notify=said.append)
    assert helpers == [["solve_s"]]
    assert done == ["imc_step", "closed_loop", "helper done", "solve_s"]
    est = P.COMPILE_ESTIMATE_S
    about = max(est["solve_s"], est["imc_step"] + est["closed_loop"])
    assert said == [f"compiling the controller kernels once, about {about} s (cached for "
                    f"later runs)"]
    # one CPU: no helper, everything here, in order
    done.clear()
    monkeypatch.setattr(P, "_cpus", lambda: 1)
    P.prepare(("closed_loop",))
    assert helpers == [["solve_s"]] and done == ["solve_s", "imc_step", "closed_loop"]


def test_a_specialised_first_use_gives_its_inverse_to_a_second_process(monkeypatch):
    """The kernels specialised on a shape compile in two halves too: the shape's inverse
    in a helper process (named ``solve_for:p,m,deg`` for the helper's script), the step
    here; no helper with one CPU or when the cache holds the inverse. The helper is
    recorded, not run."""
    P = importlib.import_module("umodel.fast.prepare")
    started = []
    monkeypatch.setattr(P, "_start_helper", lambda names: started.append(names) or "h")
    monkeypatch.setattr(P, "_cpus", lambda: 2)
    monkeypatch.setattr(P, "holds", lambda disp, sig: False)
    assert P.specialised_inverse_helper(2, 2, 3) == "h"
    assert started == [["solve_for:2,2,3"]]
    assert "solve_for:" in P._HELPER          # the helper's script knows the name
    monkeypatch.setattr(P, "holds", lambda disp, sig: True)
    assert P.specialised_inverse_helper(2, 2, 3) is None
    monkeypatch.setattr(P, "holds", lambda disp, sig: False)
    monkeypatch.setattr(P, "_cpus", lambda: 1)
    assert P.specialised_inverse_helper(2, 2, 3) is None
    assert started == [["solve_for:2,2,3"]]

    class Stuck:                                 # a helper that never ends is stopped
        killed = False

        def wait(self, timeout=None):
            if not self.killed:
                raise subprocess.TimeoutExpired("helper", timeout)

        def poll(self):
            return 0 if self.killed else None

        def kill(self):
            self.killed = True

    stuck = Stuck()
    P.wait_helper(stuck)
    assert stuck.killed
    P.wait_helper(None)


def test_an_interrupted_cold_start_stops_its_helper(monkeypatch):
    """Ctrl-C while this process compiles: the helper is killed, not left running."""
    P = importlib.import_module("umodel.fast.prepare")
    killed = []

    class Helper:
        def __init__(self, names):
            pass

        def poll(self):
            return None

        def kill(self):
            killed.append(True)

        def wait(self, timeout=None):
            return -9

    def compile_entry(name):
        raise KeyboardInterrupt

    monkeypatch.setattr(P, "is_cached", lambda name: False)
    monkeypatch.setattr(P, "compile_entry", compile_entry)
    monkeypatch.setattr(P, "_start_helper", Helper)
    monkeypatch.setattr(P, "_cpus", lambda: 2)
    _no_compile_lock(monkeypatch, P)
    with pytest.raises(KeyboardInterrupt):
        P.prepare(("imc_step",))
    assert killed == [True]


def test_a_helper_that_hangs_is_stopped_and_the_inverse_compiled_here(monkeypatch):
    """A helper still running after the timeout is killed, and this process compiles
    the inverse itself."""
    import subprocess as sp
    P = importlib.import_module("umodel.fast.prepare")
    done, killed = [], []

    class Helper:
        def __init__(self, names):
            pass

        def wait(self, timeout=None):
            if timeout is not None and not killed:
                raise sp.TimeoutExpired("helper", timeout)
            done.append("helper stopped")

        def poll(self):
            return -9 if killed else None

        def kill(self):
            killed.append(True)

    monkeypatch.setattr(P, "is_cached", lambda name: False)
    monkeypatch.setattr(P, "compile_entry", done.append)
    monkeypatch.setattr(P, "_start_helper", Helper)
    monkeypatch.setattr(P, "_cpus", lambda: 2)
    _no_compile_lock(monkeypatch, P)
    P.prepare(("imc_step",))
    assert done == ["imc_step", "helper stopped", "solve_s"] and killed == [True]


def test_the_helper_process_compiles_into_the_same_disk_cache(tmp_path, monkeypatch):
    """The real helper: a fresh process running this umodel (even from a folder holding
    another ``umodel`` package, which ``-P`` keeps off its path), compiling the entry
    points it is given into numba's cache folder of this process's kernels (the PID
    loop, the smallest of them)."""
    pytest.importorskip("numba")
    P = importlib.import_module("umodel.fast.prepare")
    decoy = tmp_path / "cwd" / "umodel"
    decoy.mkdir(parents=True)
    (decoy / "__init__.py").write_text("raise SystemExit(3)\n")
    monkeypatch.chdir(tmp_path / "cwd")
    monkeypatch.delenv("NUMBA_DISABLE_JIT", raising=False)
    monkeypatch.setenv("UMODEL_CACHE_DIR", str(tmp_path / "elsewhere"))   # not used:
    monkeypatch.setattr(P, "_CACHE_DIR", str(tmp_path / "kernels"))       # the kernels'
    helper = P._start_helper(["pid_loop"])
    assert helper is not None
    assert helper.wait(timeout=600) == 0
    assert list((tmp_path / "kernels").rglob("pid_kernels.pid_loop-*.nbi"))
    assert not (tmp_path / "elsewhere").exists()


def test_the_helper_stops_when_its_parent_is_gone(tmp_path):
    """A parent killed (SIGKILL: no finally block runs) leaves no helper compiling."""
    import signal
    code = ("import sys, time\n"
            "import importlib\n"
            "P = importlib.import_module('umodel.fast.prepare')\n"
            "P._HELPER = P._HELPER.replace('from umodel.fast.prepare import compile_entry',"
            " 'time.sleep(120)')\n"
            "h = P._start_helper(['pid_loop'])\n"
            "print(h.pid, flush=True)\n"
            "time.sleep(120)\n")
    parent = subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE,
                              text=True)
    try:
        helper_pid = int(parent.stdout.readline())
        time.sleep(1.0)                       # the helper is up and watching
        os.kill(helper_pid, 0)                # (alive)
        parent.send_signal(signal.SIGKILL)
        parent.wait(timeout=30)
        deadline = time.monotonic() + 30
        while time.monotonic() < deadline:
            try:
                os.kill(helper_pid, 0)
            except ProcessLookupError:
                break
            _reap(helper_pid)
            time.sleep(0.2)
        else:
            os.kill(helper_pid, signal.SIGKILL)
            pytest.fail("the helper outlived its parent by 30 s")
    finally:
        if parent.poll() is None:
            parent.kill()


def _reap(pid):
    """The orphan is re-parented (to init or a subreaper); if that is this process,
    collect it so that it does not linger as a zombie."""
    try:
        os.waitpid(pid, os.WNOHANG)
    except ChildProcessError:
        pass


def test_the_helper_can_be_turned_off(monkeypatch):
    """``UMODEL_COMPILE_HELPER=0``: one process compiles everything (a machine shared
    with other jobs, or a profile of the whole compile)."""
    P = importlib.import_module("umodel.fast.prepare")
    monkeypatch.delenv("UMODEL_COMPILE_HELPER", raising=False)
    free = P._cpus()
    for off in ("0", "false", "Off", " no "):
        monkeypatch.setenv("UMODEL_COMPILE_HELPER", off)
        assert P._cpus() == 1
    monkeypatch.setenv("UMODEL_COMPILE_HELPER", "1")
    assert P._cpus() == free


_HOLD_LOCK = """
import sys
from umodel.fast.prepare import compile_lock
with compile_lock():
    print("held", flush=True)
    sys.stdin.read()                       # until the test kills this process
"""


def test_the_compile_lock_makes_a_second_process_wait_and_a_killed_holder_frees_it():
    """Processes that start at once with an empty cache compile one after the other
    (the second then loads what the first compiled): while one holds the lock another
    waits, says so once, and gets it when the holder ends, here by SIGKILL."""
    import threading
    from umodel._jitcache import numba_cache_dir
    prepare = importlib.import_module("umodel.fast.prepare")   # the module, not the function
    folder = prepare._CACHE_DIR or os.environ.get("NUMBA_CACHE_DIR") or str(numba_cache_dir())
    env = dict(os.environ, NUMBA_CACHE_DIR=str(folder),
               PYTHONPATH=str(Path(__file__).resolve().parent.parent))
    holder = subprocess.Popen([sys.executable, "-c", _HOLD_LOCK], env=env, text=True,
                              stdin=subprocess.PIPE, stdout=subprocess.PIPE)
    try:
        assert holder.stdout.readline().strip() == "held"
        said, entered = [], threading.Event()

        def second():
            with prepare.compile_lock(notify=said.append):
                entered.set()

        t = threading.Thread(target=second, daemon=True)
        t.start()
        deadline = time.monotonic() + 60
        while not said and time.monotonic() < deadline:
            time.sleep(0.05)
        assert said == ["waiting for another umodel process that is compiling the kernels "
                        "into the same cache"]
        assert not entered.is_set()          # the holder is alive: still waiting
        holder.kill()
        assert entered.wait(60), "the lock of a killed process was not released"
        t.join(10)
    finally:
        if holder.poll() is None:
            holder.kill()
        holder.wait(10)
    with prepare.compile_lock(), prepare.compile_lock():   # nested in one thread
        pass


def test_every_kernel_compile_holds_the_compile_lock(monkeypatch):
    """A kernel compiled on its first call (not through ``prepare``) holds the lock too,
    in both forms of the decorator, so that no two processes rewrite a kernel's cache
    index at once."""
    from contextlib import contextmanager
    from umodel.fast import jit
    P = importlib.import_module("umodel.fast.prepare")
    held = []

    @contextmanager
    def lock(notify=None):
        held.append("in")
        yield
        held.append("out")

    monkeypatch.setattr(P, "compile_lock", lock)

    @jit.njit
    def plus_one(x):
        return x + 1.0

    @jit.njit(cache=False)
    def twice(x):
        return 2.0 * x

    assert plus_one(1.0) == 2.0 and held == ["in", "out"]
    assert twice(2.0) == 4.0 and held == ["in", "out"] * 2
    assert plus_one(3.0) == 4.0 and len(held) == 4     # compiled: no compile, no lock


def test_ctrl_c_during_a_shape_s_first_compile_stops_its_helper_at_once(monkeypatch):
    """An interrupt while the specialised step compiles does not wait for the helper
    that compiles the shape's inverse: the helper is killed and the interrupt goes on.
    The compile and the helper are stand-ins."""
    from umodel.config import build, parse_config
    api = importlib.import_module("umodel.fast.api")

    class Helper:                    # waiting for it would let it finish its compile
        killed = waited = False

        def wait(self, timeout=None):
            self.waited = self.waited or not self.killed    # (a wait after kill reaps)

        def poll(self):
            return 0 if self.killed or self.waited else None

        def kill(self):
            self.killed = True

    helper = Helper()

    def interrupted(dispatcher):
        raise KeyboardInterrupt

    monkeypatch.setattr(api, "specialised_is_cached", lambda *shape: False)
    monkeypatch.setattr(api, "specialised_inverse_helper", lambda *shape: helper)
    monkeypatch.setattr(api, "_entry_point", interrupted)
    b = build(parse_config({"steps": 50, "plant": {"type": "heat-exchanger"},
                            "reference": {"type": "reachable-steps", "hold": 20}}))
    with pytest.raises(KeyboardInterrupt):
        api.FastIMC.from_reference(b.controller, specialise=True)
    assert helper.killed and not helper.waited
