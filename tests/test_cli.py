"""The command-line contract (CONTRACT.md sections 2-3).

Every configuration mistake ends with exit status 2, exactly one line on stderr naming
the key path, no traceback, nothing on stdout. Most cases run in-process through
``umodel.cli.main.main``; a few run ``python -m umodel`` as a user would.
"""

from __future__ import annotations

import json
import os
import signal
from types import SimpleNamespace
import subprocess
import sys
import time
import math

import numpy as np
import pytest

from conftest import REPO, run_cli_subprocess, write_toml

BASE = """\
steps = 60
seed = 0

[plant]
type = "umodel"
c0 = [0.2, -0.1]
a = [[[0.5, 0.1], [0.0, 0.4]]]
coefficients = [[[1.0, 0.3], [0.2, 0.8]], [[0.3, 0.0], [0.0, -0.2]]]
u_min = [-1.0, -1.0]
u_max = [1.0, 1.0]

[reference]
type = "reachable-steps"
hold = 20

[controller]
type = "umodel-imc"
estimator = "nlms"
learning_rate = 0.5

[metrics]
warmup = 10
"""

HAMMERSTEIN = """\
steps = 60

[plant]
type = "hammerstein"
poly = [[0.0, 1.0, 0.2], [0.1, 0.5, -0.1]]
a = [[[0.4, 0.0], [0.1, 0.3]]]
b = [[[1.0, 0.2], [0.0, 0.8]]]
u_min = [-1.0, 0.0]
u_max = [1.0, 2.0]

[reference]
type = "steps"
levels = [[0.5, 0.8], [1.0, 0.6]]
hold = 20
"""


def _strict_json(text):
    """Parse JSON refusing NaN / Infinity (which json.loads would accept)."""
    def bad(token):
        raise ValueError(f"non-finite number {token} in JSON")
    return json.loads(text, parse_constant=bad)


def _sub(text, old, new, count=1):
    assert old in text, old
    return text.replace(old, new, count)


# ------------------------------------------------------------ section 2
def _check_summary(s, p, m, steps):
    for key in ("outputs", "inputs", "steps"):
        assert isinstance(s[key], int) and not isinstance(s[key], bool)
    assert (s["outputs"], s["inputs"], s["steps"]) == (p, m, steps)
    for key in ("rmse", "relative_rmse", "iae", "ise", "max_abs_error"):
        assert isinstance(s[key], list) and len(s[key]) == p, key
        assert all(v is None or (isinstance(v, float) and math.isfinite(v)) for v in s[key])
    for key in ("rmse", "iae", "ise", "max_abs_error"):
        assert all(isinstance(v, float) and v >= 0 for v in s[key]), key
    assert isinstance(s["u_saturated_fraction"], float)
    assert 0.0 <= s["u_saturated_fraction"] <= 1.0
    assert isinstance(s["diverged"], bool)
    assert isinstance(s["seconds"], float) and s["seconds"] >= 0


def test_simulate_json_contract(tmp_path, run_cli):
    cfg = write_toml(tmp_path, BASE)
    status, out, err = run_cli("simulate", cfg, "--json")
    assert status == 0, err
    assert out.count("\n") == 1                         # exactly one JSON object
    s = _strict_json(out)
    _check_summary(s, 2, 2, 60)
    assert s["diverged"] is False
    # metrics over t >= warmup of r - y° against a recomputation from the log
    status, _, err = run_cli("simulate", cfg, "--log", tmp_path / "log.csv")
    assert status == 0, err
    log = np.genfromtxt(tmp_path / "log.csv", delimiter=",", names=True)
    e = log["r_y1"][10:] - log["y_y1"][10:]
    assert s["rmse"][0] == pytest.approx(np.sqrt(np.mean(e ** 2)), rel=1e-6)
    assert s["max_abs_error"][0] == pytest.approx(np.max(np.abs(e)), rel=1e-6)


def test_simulate_json_via_python_m(tmp_path):
    status, out, err = run_cli_subprocess("simulate", write_toml(tmp_path, HAMMERSTEIN),
                                          "--json", "--steps", "40", "--seed", "3")
    assert status == 0, err
    s = _strict_json(out)
    _check_summary(s, 2, 2, 40)


def test_simulate_overrides_and_human_summary(tmp_path, run_cli):
    cfg = write_toml(tmp_path, BASE)
    status, out, err = run_cli("simulate", cfg, "--steps", "30", "--json")
    assert status == 0 and _strict_json(out)["steps"] == 30
    a = _strict_json(run_cli("simulate", cfg, "--json", "--seed", "1")[1])
    b = _strict_json(run_cli("simulate", cfg, "--json", "--seed", "1")[1])
    assert a["rmse"] == b["rmse"]                       # the seed fixes the run
    status, out, err = run_cli("simulate", cfg)
    assert status == 0 and "rmse" in out and err == ""


def test_relative_rmse_null_for_constant_reference(tmp_path, run_cli):
    text = HAMMERSTEIN.replace("levels = [[0.5, 0.8], [1.0, 0.6]]", "levels = [[0.5, 0.8]]")
    status, out, err = run_cli("simulate", write_toml(tmp_path, text), "--json")
    assert status == 0, err
    s = _strict_json(out)
    assert s["relative_rmse"] == [None, None]
    assert all(v is not None for v in s["rmse"])


@pytest.mark.filterwarnings("ignore:overflow encountered:RuntimeWarning")
@pytest.mark.parametrize("via", ["inprocess", "subprocess"])
def test_diverging_run_reports_diverged_without_nan(tmp_path, run_cli, via):
    """Plain LMS with a huge constant rate blows up: ``diverged: true``, no NaN in JSON."""
    text = _sub(BASE, 'estimator = "nlms"\nlearning_rate = 0.5',
                'estimator = "lms"\nlearning_rate = 1e6')
    cfg = write_toml(tmp_path, text)
    if via == "inprocess":
        status, out, err = run_cli("simulate", cfg, "--json")
    else:
        status, out, err = run_cli_subprocess("simulate", cfg, "--json")
    assert status == 0, err
    assert "NaN" not in out and "Infinity" not in out
    s = _strict_json(out)
    assert s["diverged"] is True
    # the controller left the loop when it declared divergence and the input was held
    # (the plant, stable and driven inside its limits, stays finite): the whole run is
    # there, and every metric is a finite number (CONTRACT section 2: lists of numbers)
    assert s["steps"] == 60 and s["steps_run"] == 60 and s["diverged_at"] < 60
    for key in ("rmse", "relative_rmse", "iae", "ise", "max_abs_error"):
        assert all(isinstance(v, float) and math.isfinite(v) for v in s[key]), key
    assert isinstance(s["u_saturated_fraction"], float)


# ------------------------------------------------------------ section 3
ERRORS = [
    # missing keys
    ("missing steps", lambda t: _sub(t, "steps = 60\n", ""), "steps"),
    ("missing plant", lambda t: t.split("[plant]")[0] + "[reference]" + t.split("[reference]")[1],
     "plant"),
    ("missing plant.type", lambda t: _sub(t, 'type = "umodel"\n', ""), "plant.type"),
    ("missing plant.u_max", lambda t: _sub(t, "u_max = [1.0, 1.0]\n", ""), "plant.u_max"),
    ("missing reference", lambda t: t.split("[reference]")[0] + "[controller]"
     + t.split("[controller]")[1], "reference"),
    ("missing reference.hold", lambda t: _sub(t, "hold = 20\n", ""), "reference.hold"),
    # unknown keys, at top level and in each table
    ("unknown top", lambda t: "colour = 1\n" + t, "colour"),
    ("unknown plant", lambda t: _sub(t, "[plant]\n", "[plant]\ncolour = 1\n"), "plant.colour"),
    ("unknown reference", lambda t: _sub(t, "[reference]\n", "[reference]\ncolour = 1\n"),
     "reference.colour"),
    ("unknown controller", lambda t: _sub(t, "[controller]\n", "[controller]\ncolour = 1\n"),
     "controller.colour"),
    ("unknown metrics", lambda t: _sub(t, "[metrics]\n", "[metrics]\ncolour = 1\n"),
     "metrics.colour"),
    ("unknown table", lambda t: t + "\n[extra]\nx = 1\n", "extra"),
    # wrong types
    ("steps string", lambda t: _sub(t, "steps = 60", 'steps = "sixty"'), "steps"),
    ("steps float", lambda t: _sub(t, "steps = 60", "steps = 60.5"), "steps"),
    ("seed bool", lambda t: _sub(t, "seed = 0", "seed = true"), "seed"),
    ("plant not a table", lambda t: "plant = 3\n" + t.replace("[plant]", "[plant_x]"), None),
    ("type number", lambda t: _sub(t, 'type = "umodel"', "type = 1"), "plant.type"),
    ("c0 number", lambda t: _sub(t, "c0 = [0.2, -0.1]", "c0 = 0.2"), "plant.c0"),
    ("c0 strings", lambda t: _sub(t, "c0 = [0.2, -0.1]", 'c0 = [0.2, "x"]'), "plant.c0[1]"),
    ("hold string", lambda t: _sub(t, "hold = 20", 'hold = "20"'), "reference.hold"),
    ("learning_rate string", lambda t: _sub(t, "learning_rate = 0.5", 'learning_rate = "big"'),
     "controller.learning_rate"),
    ("estimator unknown", lambda t: _sub(t, 'estimator = "nlms"', 'estimator = "adam"'),
     "controller.estimator"),
    ("noise string", lambda t: _sub(t, 'type = "umodel"\n', 'type = "umodel"\nnoise_snr_db = "x"\n'),
     "plant.noise_snr_db"),
    # wrong shapes
    ("c0 length", lambda t: _sub(t, "c0 = [0.2, -0.1]", "c0 = [0.2, -0.1, 0.0]"), "plant.c0"),
    ("a shape", lambda t: _sub(t, "a = [[[0.5, 0.1], [0.0, 0.4]]]", "a = [[[0.5, 0.1, 0.0], [0.0, 0.4, 0.0]]]"),
     "plant.a[0]"),
    ("coefficients[1] shape", lambda t: _sub(t, "[[0.3, 0.0], [0.0, -0.2]]]", "[[0.3, 0.0, 1.0], [0.0, -0.2, 1.0]]]"),
     "plant.coefficients[1]"),
    ("ragged matrix", lambda t: _sub(t, "[[0.5, 0.1], [0.0, 0.4]]", "[[0.5, 0.1], [0.0]]"),
     "plant.a[0]"),
    ("u_min length", lambda t: _sub(t, "u_min = [-1.0, -1.0]", "u_min = [-1.0]"), "plant.u_min"),
    # non-finite numbers
    ("c0 nan", lambda t: _sub(t, "c0 = [0.2, -0.1]", "c0 = [nan, -0.1]"), "plant.c0[0]"),
    ("u_max inf", lambda t: _sub(t, "u_max = [1.0, 1.0]", "u_max = [1.0, inf]"), "plant.u_max[1]"),
    ("lr inf", lambda t: _sub(t, "learning_rate = 0.5", "learning_rate = inf"),
     "controller.learning_rate"),
    ("noise nan", lambda t: _sub(t, 'type = "umodel"\n', 'type = "umodel"\nnoise_snr_db = nan\n'),
     "plant.noise_snr_db"),
    ("steps inf", lambda t: _sub(t, "steps = 60", "steps = inf"), "steps"),
    # limits and holds
    ("u_min == u_max", lambda t: _sub(t, "u_min = [-1.0, -1.0]", "u_min = [-1.0, 1.0]"),
     "plant.u_min"),
    ("u_min > u_max", lambda t: _sub(t, "u_min = [-1.0, -1.0]", "u_min = [2.0, -1.0]"),
     "plant.u_min"),
    ("hold 0", lambda t: _sub(t, "hold = 20", "hold = 0"), "reference.hold"),
    ("hold negative", lambda t: _sub(t, "hold = 20", "hold = -3"), "reference.hold"),
    ("steps 0", lambda t: _sub(t, "steps = 60", "steps = 0"), "steps"),
    ("rls forgetting > 1", lambda t: _sub(t, 'estimator = "nlms"\nlearning_rate = 0.5',
                                          'estimator = "rls"\nlearning_rate = 1.5'),
     "controller.learning_rate"),
    ("unstable a", lambda t: _sub(t, "a = [[[0.5, 0.1], [0.0, 0.4]]]", "a = [[[1.5, 0.1], [0.0, 0.4]]]"),
     "plant.a"),
    ("warmup negative", lambda t: _sub(t, "warmup = 10", "warmup = -1"), "metrics.warmup"),
    # bad TOML
    ("bad toml", lambda t: _sub(t, "steps = 60", "steps = = 60"), "run.toml"),
    ("duplicate key", lambda t: _sub(t, "seed = 0", "seed = 0\nseed = 1"), "run.toml"),
]


def _assert_config_error(status, out, err, path):
    assert status == 2, (status, err)
    assert out == ""
    assert "Traceback" not in err
    lines = err.strip("\n").split("\n")
    assert len(lines) == 1, err
    if path is not None:
        assert path in lines[0], (path, lines[0])
    return lines[0]


@pytest.mark.parametrize("name,edit,path", ERRORS, ids=[e[0] for e in ERRORS])
def test_configuration_mistakes_exit_2(name, edit, path, tmp_path, run_cli):
    cfg = write_toml(tmp_path, edit(BASE))
    status, out, err = run_cli("simulate", cfg, "--json")
    line = _assert_config_error(status, out, err, path)
    if path is not None and path != "run.toml":
        assert f" {path}: " in line or f" {path} " in line


def test_contract_example_message_for_b0(tmp_path, run_cli):
    """CONTRACT.md section 3: a 2x2 plant with a 2x3 ``b[0]`` is reported on ``b[0]``."""
    text = _sub(HAMMERSTEIN, "b = [[[1.0, 0.2], [0.0, 0.8]]]", "b = [[[1.0, 0.2, 0.0], [0.0, 0.8, 0.0]]]")
    status, out, err = run_cli("simulate", write_toml(tmp_path, text), "--json")
    line = _assert_config_error(status, out, err, "plant.b[0]")
    assert line.endswith("plant.b[0]: expected a 2x2 matrix, got 2x3")


def test_hammerstein_b1_shape(tmp_path, run_cli):
    text = _sub(HAMMERSTEIN, "b = [[[1.0, 0.2], [0.0, 0.8]]]",
                "b = [[[1.0, 0.2], [0.0, 0.8]], [[1.0, 0.2, 0.0], [0.0, 0.8, 0.0]]]")
    status, out, err = run_cli("simulate", write_toml(tmp_path, text), "--json")
    line = _assert_config_error(status, out, err, "plant.b[1]")
    assert line.endswith("plant.b[1]: expected a 2x2 matrix, got 2x3")


def test_reference_levels_shape(tmp_path, run_cli):
    text = _sub(HAMMERSTEIN, "levels = [[0.5, 0.8], [1.0, 0.6]]", "levels = [[0.5, 0.8, 1.0]]")
    status, out, err = run_cli("simulate", write_toml(tmp_path, text), "--json")
    _assert_config_error(status, out, err, "reference.levels")


def test_heat_exchanger_limits_checked(tmp_path, run_cli):
    text = "steps = 10\n[plant]\ntype = \"heat-exchanger\"\nu_min = [0.5, 0.5]\n" \
           "u_max = [0.5, 1.0]\n[reference]\ntype = \"reachable-steps\"\nhold = 5\n"
    status, out, err = run_cli("simulate", write_toml(tmp_path, text), "--json")
    _assert_config_error(status, out, err, "plant.u_min")


def test_unreadable_files(tmp_path, run_cli):
    missing = tmp_path / "nope.toml"
    status, out, err = run_cli("simulate", missing, "--json")
    _assert_config_error(status, out, err, str(missing))
    status, out, err = run_cli("simulate", tmp_path, "--json")       # a folder
    _assert_config_error(status, out, err, str(tmp_path))
    binary = tmp_path / "bin.toml"
    binary.write_bytes(b"\xff\xfe\x00steps")
    status, out, err = run_cli("simulate", binary, "--json")
    _assert_config_error(status, out, err, str(binary))


@pytest.mark.parametrize("args,path", [
    (["--steps", "0"], "--steps"),
    (["--seed", "-1"], "--seed"),
    (["--log", "out.xyz"], "--log"),
    (["--log", "/no/such/folder/log.csv"], "--log"),
])
def test_bad_options_exit_2(args, path, tmp_path, run_cli):
    status, out, err = run_cli("simulate", write_toml(tmp_path, BASE), "--json", *args)
    _assert_config_error(status, out, err, path)


@pytest.mark.parametrize("name", ["unknown plant key", "nan", "bad toml", "missing file"])
def test_configuration_mistakes_via_python_m(name, tmp_path):
    """The same contract seen from a real process: exit 2, one line, no traceback."""
    text = {"unknown plant key": _sub(BASE, "[plant]\n", "[plant]\ncolour = 1\n"),
            "nan": _sub(BASE, "c0 = [0.2, -0.1]", "c0 = [nan, -0.1]"),
            "bad toml": BASE + "\n[plant\n",
            "missing file": None}[name]
    cfg = tmp_path / "missing.toml" if text is None else write_toml(tmp_path, text)
    status, out, err = run_cli_subprocess("simulate", cfg, "--json")
    path = {"unknown plant key": "plant.colour", "nan": "plant.c0[0]"}.get(name, str(cfg))
    _assert_config_error(status, out, err, path)


def test_analyze_mistakes_exit_2(tmp_path, run_cli):
    status, out, err = run_cli("analyze", write_toml(tmp_path, _sub(BASE, "hold = 20", "hold = 0")),
                               "--json")
    _assert_config_error(status, out, err, "reference.hold")
    pid = _sub(BASE, 'type = "umodel-imc"\nestimator = "nlms"\nlearning_rate = 0.5',
               'type = "pid"')
    status, out, err = run_cli("analyze", write_toml(tmp_path, pid, "pid.toml"), "--json")
    _assert_config_error(status, out, err, "controller.type")


@pytest.mark.parametrize("args,named", [(["--steps", "abc"], "'abc'"),
                                        (["--no-such-option"], "--no-such-option"),
                                        ([], "config")])
def test_usage_mistakes_are_one_line(args, named, tmp_path):
    """argparse's usage errors too: exit 2, one line on stderr naming the mistake."""
    cfg = [] if args == [] else [str(write_toml(tmp_path, BASE))]
    status, out, err = run_cli_subprocess("simulate", *cfg, *args)
    assert status == 2 and out == ""
    lines = err.strip().splitlines()
    assert len(lines) == 1 and "error:" in lines[0] and "--help" in lines[0], err
    assert named in lines[0]


def test_no_command_and_version(run_cli):
    status, out, _ = run_cli()
    assert status == 2 and "simulate" in out
    status, out, _ = run_cli("--version")
    assert status == 0 and out.startswith("umodel ")


def test_a_missing_optional_dependency_names_the_extra(tmp_path, monkeypatch, capsys):
    """Without the sweep extra, plot-sweep says which package is missing and how to
    install it (exit 1: a failure while running, CONTRACT.md section 3), instead of
    calling the table unreadable; the same for any command via umodel.cli.main."""
    import sys
    from umodel.cli.main import _missing_extra, main
    table = tmp_path / "results.parquet"
    table.write_bytes(b"PAR1")
    monkeypatch.setitem(sys.modules, "pyarrow", None)      # import pyarrow fails
    assert main(["plot-sweep", str(table)]) == 1
    err = capsys.readouterr().err
    assert "'pyarrow'" in err and "pip install 'umodel[sweep]'" in err
    assert "Traceback" not in err and len(err.strip().splitlines()) == 1
    assert _missing_extra(ModuleNotFoundError("x", name="serial.tools")) == ("serial",
                                                                            "realtime")
    assert _missing_extra(ModuleNotFoundError("x", name="numpy")) is None


def test_ctrl_c_while_the_commands_load_is_an_interruption(run_cli, monkeypatch):
    """A Ctrl-C while the sub-commands import numpy, numba and the library: one line,
    exit 130, no traceback."""
    import importlib

    import umodel.cli.main  # noqa: F401
    cli_main = sys.modules["umodel.cli.main"]      # (umodel.cli.main is also the function)
    real = importlib.import_module

    def slow_import(name, *args, **kwargs):
        if name == "umodel.cli.simulate":
            raise KeyboardInterrupt
        return real(name, *args, **kwargs)

    monkeypatch.setattr(cli_main.importlib, "import_module", slow_import)
    status, out, err = run_cli("simulate", "examples/heat_exchanger.toml")
    assert status == 130 and err.strip() == "umodel: interrupted"


def test_import_umodel_loads_nothing_heavy():
    """``import umodel`` and the command's module load no numpy, numba or library code
    (PEP 562 names), so a Ctrl-C at start lands in the command's handler."""
    code = ("import sys, umodel.cli.main, umodel; "
            "print(sorted(m for m in ('numpy', 'numba', 'umodel.config', 'umodel.simulation')"
            " if m in sys.modules)); print(umodel.simulate.__module__)")
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                          timeout=120, cwd=REPO)
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.split("\n")[:2] == ["[]", "umodel.simulation.closed_loop"]


@pytest.mark.parametrize("delay", [0.2, 0.6, 1.5])
def test_sigint_at_start_never_prints_a_traceback(delay):
    """SIGINT at several points of a command's start (imports, compile or cache load, the
    run): exit 130 with one line, or, before Python's own handler is in place, the
    default death by the signal. Never a traceback."""
    env = dict(os.environ, PYTHONPATH=str(REPO), MPLBACKEND="Agg")
    # (a shell without job control starts background jobs with SIGINT ignored, and
    # Python then installs no handler: the child gets the default disposition back)
    proc = subprocess.Popen([sys.executable, "-m", "umodel", "simulate",
                             "examples/heat_exchanger.toml", "--steps", "200000"],
                            cwd=REPO, env=env, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True,
                            preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
    time.sleep(delay)
    proc.send_signal(signal.SIGINT)
    out, err = proc.communicate(timeout=120)
    assert "Traceback" not in err, err
    assert proc.returncode in (130, -signal.SIGINT), (proc.returncode, err)
    if proc.returncode == 130:
        assert err.strip().splitlines()[-1].endswith("interrupted")


def test_a_ctrl_c_lost_on_its_way_still_ends_the_command_as_interrupted(monkeypatch,
                                                                       capsys):
    """A KeyboardInterrupt that C code clears (here: a command that swallows it, as a
    C attribute lookup can) would let the command finish with exit 0, as if no Ctrl-C
    had come; umodel's SIGINT handler notes the signal, and the command ends with one
    line and exit 130 (its work kept)."""
    import importlib
    cli_main = importlib.import_module("umodel.cli.main")   # the module, not main()
    if signal.getsignal(signal.SIGINT) is not signal.default_int_handler:
        pytest.skip("this process does not run Python's own SIGINT handler")

    def swallowing(handlers, args, debug):
        try:
            signal.raise_signal(signal.SIGINT)
        except KeyboardInterrupt:
            pass                          # lost: the command goes on and succeeds
        return 0

    monkeypatch.setattr(cli_main, "_dispatch", swallowing)
    assert cli_main.main(["simulate", "examples/heat_exchanger.toml"]) == 130
    assert capsys.readouterr().err.strip().splitlines() == ["umodel: interrupted"]
    # the handler is Python's own again afterwards, and a command that is not
    # interrupted is left alone
    assert signal.getsignal(signal.SIGINT) is signal.default_int_handler
    monkeypatch.setattr(cli_main, "_dispatch", lambda handlers, args, debug: 0)
    assert cli_main.main(["simulate", "examples/heat_exchanger.toml"]) == 0


def test_a_ctrl_c_inside_a_c_callback_is_delivered_again_not_printed(capsys):
    """A Ctrl-C that lands while C code has called back into Python (llvmlite does, while
    numba compiles or loads a kernel) cannot propagate from there; under ``umodel``'s
    hook it reaches the main thread right after, as an ordinary KeyboardInterrupt, and
    no "Exception ignored ... Traceback" is printed. Here a ctypes callback raises it."""
    import ctypes
    from umodel.cli.main import _interrupt_hook

    def callback():
        raise KeyboardInterrupt

    seen = []
    hook = _interrupt_hook(seen.append)
    cb = ctypes.CFUNCTYPE(None)(callback)
    previous = sys.unraisablehook
    sys.unraisablehook = hook
    # Python's own SIGINT handler, which the re-delivery needs: a test process started
    # as a background job of a shell without job control inherits SIGINT ignored
    old_int = signal.signal(signal.SIGINT, signal.default_int_handler)
    try:
        with pytest.raises(KeyboardInterrupt):
            cb()
            for _ in range(3000):          # delivered a moment later, here
                time.sleep(0.01)
    finally:
        sys.unraisablehook = previous
        signal.signal(signal.SIGINT, old_int)
    assert seen == []                      # not passed on to the printing hook
    assert "Traceback" not in capsys.readouterr().err
    # an interrupted compile's half-built LLVM object fails in its finalizer: dropped
    from llvmlite.binding.ffi import ObjectRef
    hook(SimpleNamespace(exc_value=AttributeError("'ValueRef' object has no attribute "
                                                  "'_as_parameter_'"),
                         object=ObjectRef.__del__))
    assert seen == []
    # any other unraisable exception still goes to the previous hook
    other = SimpleNamespace(exc_value=ValueError("x"), object=None)
    mine = SimpleNamespace(exc_value=AttributeError("x"), object=_an_object_of_this_module)
    hook(other)
    hook(mine)
    assert seen == [other, mine]


def _an_object_of_this_module():
    """(not from llvmlite: its AttributeError is reported, for the test above)"""


def test_a_bare_import_reaches_every_subpackage():
    """``import umodel`` then ``umodel.plants.FunctionPlant`` (CONTRACT section 4), in a
    fresh process where nothing else imported the folder; every folder and module of
    the package is reachable that way."""
    pkg = REPO / "umodel"
    names = sorted({p.stem for p in pkg.iterdir()
                    if (p.is_dir() and (p / "__init__.py").exists())
                    or (p.suffix == ".py" and not p.stem.startswith("_"))})
    code = ("import umodel; "
            f"missing = [n for n in {names!r} if not hasattr(umodel, n)]; "
            "print(missing, umodel.plants.FunctionPlant.__name__, "
            "umodel.plants.from_control.__name__)")
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                          timeout=120, cwd=REPO)
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.split() == ["[]", "FunctionPlant", "from_control"]
