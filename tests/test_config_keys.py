"""The documented keys are the schema's (umodel.config.keys): one source for the reader,
the messages and the tables of docs/configuration.md."""

import re
from pathlib import Path

import pytest

from umodel.config import parse_config
from umodel.config.keys import (IMC_KEYS, PLANT_KEYS, REFERENCE_KEYS, markdown_table,
                                markdown_tables, path_of)
from umodel.config.run import COMMON_PLANT_KEYS, _imc_keys
from umodel.config.schema import Table
from umodel.errors import ConfigError

DOC = Path(__file__).resolve().parents[1] / "docs" / "configuration.md"
BLOCK = re.compile(r"<!-- keys: ([\w.-]+) -->\n(.*?)\n<!-- /keys -->", re.S)


def test_docs_key_table_is_the_schema():
    text = DOC.read_text()
    block = re.search(r"<!-- keys: controller -->\n(.*?)\n<!-- /keys -->", text, re.S)
    assert block, "docs/configuration.md lost its generated key table"
    assert block.group(1).strip() == markdown_table().strip()


def test_every_documented_table_is_the_schema_and_every_type_is_documented():
    documented = {m.group(1): m.group(2).strip() for m in BLOCK.finditer(DOC.read_text())}
    tables = markdown_tables()
    assert set(documented) == set(tables)
    assert {f"plant.{t}" for t in PLANT_KEYS} | {f"reference.{t}" for t in REFERENCE_KEYS} \
        <= set(documented)
    for name, table in tables.items():
        assert documented[name] == table.strip(), f"docs/configuration.md: {name}"


def test_the_reader_accepts_exactly_the_schema_keys():
    assert _imc_keys() == {"type", *IMC_KEYS}


# a valid table of every built-in type, with every key the type takes that can be given
# at once (python: x0 is for python-control systems only; fmu: test_fmu.py)
UMODEL_1 = {"type": "umodel", "c0": [0.0], "a": [[[0.5]]], "coefficients": [[[1.0]]],
            "u_min": [-1.0], "u_max": [1.0]}
PLANTS = {
    "heat-exchanger": {"u_min": [0.0, 0.0], "u_max": [1.0, 1.0], "cubic": 24.201},
    "hammerstein": {"poly": [[0.0, 1.0, 0.2]], "a": [[[0.5]]], "b": [[[1.0]]],
                    "u_min": [-1.0], "u_max": [1.0]},
    "umodel": {k: v for k, v in UMODEL_1.items() if k != "type"},
    "python": {"factory": "umodel.plants:heat_exchanger", "params": {"cubic": 24.201},
               "u_min": [0.0, 0.0], "u_max": [1.0, 1.0], "dt": 1.0},
    "robot-arm": {k.name: k.default for k in PLANT_KEYS["robot-arm"]},
}
REFERENCES = {
    "steps": ({"levels": [[0.5], [-0.2]], "hold": 10, "allow_unreachable": False}, UMODEL_1),
    "random-steps": ({"low": [-0.5], "high": [0.5], "hold": 10,
                      "allow_unreachable": False}, UMODEL_1),
    "reachable-steps": ({"hold": 10, "margin": 0.1}, UMODEL_1),
    "sine": ({"offset": [0.0], "amplitude": [0.2], "period": 20.0, "phase": [0.1]},
             UMODEL_1),
    "multisine": ({"offset": [0.0], "amplitude": [0.2], "periods": [10.0, 25.0]}, UMODEL_1),
    "workspace-steps": ({"hold_s": 1.0, "margin_deg": 5.0, "elbow": "down",
                         "targets": [[0.3, 0.2]]}, {"type": "robot-arm"}),
    "file": ({"path": "ref.csv", "interpolation": "linear"}, UMODEL_1),
}


def _run(plant: dict, reference: dict, tmp_path) -> dict:
    (tmp_path / "ref.csv").write_text("t,y1\n0,0.1\n5,0.2\n")
    return {"steps": 20, "plant": plant, "reference": reference,
            "__dir__": str(tmp_path)}


def _cases():
    for t, keys in PLANTS.items():
        yield "plant", t, keys
    for t, (keys, _) in REFERENCES.items():
        yield "reference", t, keys


def test_every_built_in_type_is_covered_here():
    assert set(PLANTS) | {"fmu"} == set(PLANT_KEYS)
    assert set(REFERENCES) == set(REFERENCE_KEYS)


def _tables(table: str, kind: str, keys: dict, tmp_path) -> dict:
    if table == "plant":
        ref = ({"type": "workspace-steps"} if kind == "robot-arm" else
               {"type": "reachable-steps", "hold": 10})
        return _run({"type": kind, **keys}, ref, tmp_path)
    return _run(REFERENCES[kind][1], {"type": kind, **keys}, tmp_path)


@pytest.mark.parametrize("table,kind,keys", list(_cases()),
                         ids=[f"{a}.{b}" for a, b, _ in _cases()])
def test_a_table_with_every_key_parses_and_reads_only_its_keys(table, kind, keys, tmp_path,
                                                               monkeypatch):
    schema = (PLANT_KEYS if table == "plant" else REFERENCE_KEYS)[kind]
    assert set(keys) <= {k.name for k in schema}
    asked = set()
    raw = Table.raw

    def recording(self, key, *default):
        if self.path == table:
            asked.add(key)
        return raw(self, key, *default)
    monkeypatch.setattr(Table, "raw", recording)
    parse_config(_tables(table, kind, keys, tmp_path))
    allowed = {"type", *(k.name for k in schema)}
    if table == "plant":
        allowed |= {k.name for k in COMMON_PLANT_KEYS}
    assert set(keys) <= asked                  # every key given was read ...
    assert asked <= allowed, asked - allowed   # ... and no key outside the schema


@pytest.mark.parametrize("table,kind,keys", list(_cases()),
                         ids=[f"{a}.{b}" for a, b, _ in _cases()])
def test_a_typo_of_any_key_gets_a_did_you_mean(table, kind, keys, tmp_path):
    for name in keys:
        if len(name) < 2:      # "a", "b": no word is near enough to be a suggestion
            continue
        typo = name + name[-1]
        given = {(typo if k == name else k): v for k, v in keys.items()}
        with pytest.raises(ConfigError) as exc:
            parse_config(_tables(table, kind, given, tmp_path))
        msg = str(exc.value)
        # an optional key: the typo is unknown; a required one: it is missing, and the
        # typo is what stands in its place
        assert (msg == f"{table}.{typo}: unknown key (did you mean {name!r}?)"
                or msg == f"{table}.{name}: missing required key ({typo!r} is there: a "
                          f"misspelling of {name!r}?)"), msg


def test_a_library_parameter_error_is_named_for_its_key():
    keys = PLANT_KEYS["robot-arm"]
    assert path_of("ArmParams.q1_limit", keys) == "plant.q1_limit_deg"
    assert path_of("ArmParams.m1", keys) == "plant.m1"
    assert path_of("RobotArm.dt", keys) == "plant.dt"
    fmu = PLANT_KEYS["fmu"]
    assert path_of("FMUPlant.outputs[1]", fmu) == "plant.outputs[1]"
    assert path_of("FMUPlant.start.h1", fmu) == "plant.start.h1"
    assert path_of("FMUPlant.u_min", fmu) == "plant.u_min"
    assert path_of("FMUPlant.u_max", fmu) == "plant.u_max"
