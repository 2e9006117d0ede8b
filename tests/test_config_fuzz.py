"""Fuzzing the configuration reader (Hypothesis): whatever the file holds, reading it ends
in a checked configuration or in a ConfigError naming a key (exit status 2), never in
another exception (a traceback) or a hang.

Valid configurations of every plant type are mutated (a value replaced by one of any
type and size, a key removed, renamed or added, a table nested deep) and read as a dict
(``parse_config``) and as TOML text (``load_config``); TOML text is also mutated byte by
byte. Examples and the per-example deadline are bounded so that the file runs in a few
seconds; the deadline is far above the milliseconds a read takes, so a loaded machine
cannot break it.
"""

from __future__ import annotations

import copy
import json
import math

from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from umodel.config import load_config, parse_config
from umodel.errors import ConfigError

BASES = [
    {"steps": 200, "seed": 0, "plant": {"type": "heat-exchanger", "noise_snr_db": 20},
     "reference": {"type": "reachable-steps", "hold": 50}},
    {"steps": 60, "plant": {"type": "umodel", "c0": [0.2, -0.1],
                            "a": [[[0.5, 0.1], [0.0, 0.4]]],
                            "coefficients": [[[1.0, 0.3], [0.2, 0.8]],
                                             [[0.3, 0.0], [0.0, -0.2]]],
                            "u_min": [-1.0, -1.0], "u_max": [1.0, 1.0]},
     "reference": {"type": "reachable-steps", "hold": 20},
     "controller": {"type": "umodel-imc", "estimator": "nlms", "learning_rate": 0.5},
     "metrics": {"warmup": 10}},
    {"steps": 60, "plant": {"type": "hammerstein", "poly": [[0.0, 1.0, 0.2], [0.1, 0.5, -0.1]],
                            "a": [[[0.4, 0.0], [0.1, 0.3]]], "b": [[[1.0, 0.2], [0.0, 0.8]]],
                            "u_min": [-1.0, 0.0], "u_max": [1.0, 2.0]},
     "reference": {"type": "steps", "levels": [[0.5, 0.8], [1.0, 0.6]], "hold": 20},
     "controller": {"type": "pid", "kp": 0.5, "ki": 0.1, "kd": 0.0}},
    {"steps": 100, "plant": {"type": "robot-arm", "load": "strings", "dt": 0.1},
     "reference": {"type": "workspace-steps", "hold_s": 4.0}},
]

#: keys that occur in configurations (so that a mutation often hits a real one)
KEYS = sorted({"steps", "seed", "plant", "reference", "controller", "metrics", "type",
               "noise_snr_db", "cubic", "u_min", "u_max", "poly", "a", "b", "c0",
               "coefficients", "levels", "hold", "low", "high", "margin", "estimator",
               "learning_rate", "degree", "a0", "output_lags", "input_lags", "rbf_neurons",
               "newton_max_iter", "excitation_steps", "warmup", "kp", "ki", "kd", "dt",
               "substeps", "l1", "sensor_seed", "hold_s", "string_stiffness_scale",
               "targets", "stpes", "sede"})

scalars = st.one_of(
    st.integers(min_value=-10 ** 6, max_value=10 ** 6),
    st.sampled_from([0, 1, -1, 2 ** 31, 2 ** 63, 10 ** 18, 10 ** 400, -10 ** 400]),
    st.floats(allow_nan=True, allow_infinity=True),
    st.sampled_from([0.0, -0.0, 1e-300, 1e308, -1e308, 1e200, 5e-324]),
    st.booleans(),
    st.text(max_size=8),
    st.sampled_from(["heat-exchanger", "umodel", "steps", "pid", "nlms", "rls", "strings"]),
)
values = st.recursive(scalars, lambda inner: st.one_of(
    st.lists(inner, max_size=4), st.dictionaries(st.sampled_from(KEYS), inner, max_size=3)),
    max_leaves=12)


def _paths(data, prefix=()):
    """Every (table path, key) of a nested dict."""
    for k, v in data.items():
        yield prefix, k
        if isinstance(v, dict):
            yield from _paths(v, prefix + (k,))


def _node(data, path):
    for k in path:
        data = data[k]
    return data


@st.composite
def mutated(draw):
    data = copy.deepcopy(draw(st.sampled_from(BASES)))
    for _ in range(draw(st.integers(1, 3))):
        places = list(_paths(data))
        if not places:
            break
        path, key = draw(st.sampled_from(places))
        node = _node(data, path)
        if key not in node:
            continue
        what = draw(st.sampled_from(["replace", "delete", "rename", "add", "deep"]))
        if what == "replace":
            node[key] = draw(values)
        elif what == "delete":
            del node[key]
        elif what == "rename":
            node[draw(st.sampled_from(KEYS)) + draw(st.sampled_from(["", "s", "_"]))] = \
                node.pop(key)
        elif what == "add":
            node[draw(st.sampled_from(KEYS))] = draw(values)
        else:
            deep = draw(scalars)
            for _ in range(draw(st.integers(10, 400))):
                deep = [deep]
            node[key] = deep
    return data


def _check(read):
    """``read()`` gives a configuration, or a one-line ConfigError naming a key."""
    try:
        cfg = read()
    except ConfigError as exc:
        assert exc.path, f"no key named: {exc}"
        assert "\n" not in str(exc), str(exc)
        return None
    assert 1 <= cfg.steps and cfg.plant is not None
    return cfg


def _toml_value(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, str):
        return json.dumps(v)
    if isinstance(v, float):
        return "nan" if math.isnan(v) else ("inf" if v > 0 else "-inf") \
            if math.isinf(v) else repr(v)
    if isinstance(v, list):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    if isinstance(v, dict):
        return "{" + ", ".join(f"{json.dumps(k)} = {_toml_value(x)}"
                               for k, x in v.items()) + "}"
    return str(v)


def _toml(data: dict) -> str:
    """TOML text: top-level scalars, then each table as one inline table."""
    return "\n".join(f"{json.dumps(k)} = {_toml_value(v)}" for k, v in data.items()) + "\n"


FUZZ = settings(max_examples=150, deadline=10_000, derandomize=True,
                suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])


@FUZZ
@given(mutated())
def test_mutated_dicts_read_cleanly(data):
    _check(lambda: parse_config(data))


@FUZZ
@given(mutated())
def test_mutated_files_read_cleanly(tmp_path_factory, data):
    f = tmp_path_factory.mktemp("fuzz") / "run.toml"
    f.write_text(_toml(data))
    _check(lambda: load_config(f))


@settings(max_examples=100, deadline=10_000, derandomize=True,
          suppress_health_check=[HealthCheck.too_slow])
@given(st.sampled_from(BASES), st.lists(st.tuples(st.integers(0, 10 ** 6),
                                                  st.binary(max_size=3)), max_size=4))
def test_byte_mutations_of_a_file_read_cleanly(tmp_path_factory, base, edits):
    raw = bytearray(_toml(base).encode())
    for pos, chunk in edits:
        i = pos % (len(raw) + 1)
        raw[i:i + 1] = chunk
    f = tmp_path_factory.mktemp("fuzz") / "run.toml"
    f.write_bytes(bytes(raw))
    _check(lambda: load_config(f))


def test_the_bases_are_valid():
    """The fuzz starts from configurations that read cleanly."""
    for base in BASES:
        assert _check(lambda: parse_config(copy.deepcopy(base))) is not None
