"""Sweep files: expansion, run hashes, and up-front checks (CONTRACT.md section 4)."""

from __future__ import annotations

import copy
import textwrap

import pytest

from umodel.cli.main import main as cli
from umodel.errors import ConfigError
from umodel.sweep import expand, grid_key, load_sweep, parse_sweep, run_hash

BASE = {
    "steps": 100, "seed": 0,
    "plant": {"type": "heat-exchanger", "noise_snr_db": 20},
    "reference": {"type": "reachable-steps", "hold": 50},
    "controller": {"estimator": "nlms", "learning_rate": 0.5},
}


def sweep(grid):
    return {"base": copy.deepcopy(BASE), "grid": grid}


def test_cartesian_product_last_key_fastest():
    runs = expand(parse_sweep(sweep({"controller.learning_rate": [0.1, 0.5, 1.0],
                                     "seed": [0, 1]})))
    assert [r.index for r in runs] == list(range(6))
    assert [(r.params["controller.learning_rate"], r.params["seed"]) for r in runs] == [
        (0.1, 0), (0.1, 1), (0.5, 0), (0.5, 1), (1.0, 0), (1.0, 1)]
    assert runs[3].data["controller"]["learning_rate"] == 0.5
    assert runs[3].data["seed"] == 1
    # the base is not modified by the expansion
    assert BASE["controller"]["learning_rate"] == 0.5


def test_nested_grid_tables_equal_quoted_dotted_keys(tmp_path):
    quoted = tmp_path / "a.toml"
    quoted.write_text(textwrap.dedent("""
        [base]
        steps = 100
        [base.plant]
        type = "heat-exchanger"
        [base.reference]
        type = "reachable-steps"
        hold = 50
        [grid]
        "plant.noise_snr_db" = [10, 20]
    """))
    nested = tmp_path / "b.toml"
    nested.write_text(quoted.read_text().replace('"plant.noise_snr_db"', "plant.noise_snr_db"))
    a, b = expand(load_sweep(quoted)), expand(load_sweep(nested))
    assert [r.run_id for r in a] == [r.run_id for r in b]
    # a grid path may create a key the base does not have
    assert a[0].data["plant"]["noise_snr_db"] == 10
    # both spellings at once are one path given twice, named as such
    both = tmp_path / "c.toml"
    both.write_text(quoted.read_text() + "plant.noise_snr_db = [30]\n")
    with pytest.raises(ConfigError, match="given twice") as exc:
        load_sweep(both)
    assert exc.value.path == 'grid."plant.noise_snr_db"'


def test_run_hash_is_of_the_full_configuration():
    d = copy.deepcopy(BASE)
    assert run_hash(d) == run_hash(copy.deepcopy(d))
    # key order does not matter, values do
    reordered = dict(reversed(list(d.items())))
    assert run_hash(reordered) == run_hash(d)
    d2 = copy.deepcopy(d)
    d2["plant"]["noise_snr_db"] = 21
    assert run_hash(d2) != run_hash(d)


def test_empty_grid_is_one_run():
    runs = expand(parse_sweep({"base": copy.deepcopy(BASE)}))
    assert len(runs) == 1 and runs[0].params == {}


def test_grid_key_names():
    assert grid_key("seed") == "grid.seed"
    assert grid_key("controller.learning_rate") == 'grid."controller.learning_rate"'


@pytest.mark.parametrize("grid, where", [
    ({"controller.learning_rate": [0.1, 0.5, -1.0]}, 'grid."controller.learning_rate"[2]'),
    ({"seed": [0, "one"]}, "grid.seed[1]"),
    ({"plant.nosie_snr_db": [10]}, 'grid."plant.nosie_snr_db"[0]'),
    ({"controller.estimator": ["nlms", "gradient"]}, 'grid."controller.estimator"[1]'),
    ({"plant.u_min": [[0.0, 0.0], [0.0]]}, 'grid."plant.u_min"[1]'),
    ({"seed": 3}, "grid.seed"),
    ({"seed": []}, "grid.seed"),
    ({"seed": [0, 1, 0]}, "grid.seed[2]"),
    ({"steps.x": [1]}, 'grid."steps.x"'),
    # eq38 needs a start-up excitation: caught when the runs are checked, before any runs
    ({"controller.estimator": ["eq38"], "controller.excitation_steps": [20, 0]},
     'grid."controller.excitation_steps"[1]'),
])
def test_bad_grid_names_the_value(grid, where):
    with pytest.raises(ConfigError) as err:
        expand(parse_sweep(sweep(grid)))
    assert str(err.value).startswith(where + ":"), str(err.value)


def test_error_of_a_combination_names_the_run():
    # rls needs a forgetting factor in (0, 1]; the base's 0.5 is fine, 1.5 is not
    s = sweep({"controller.estimator": ["nlms", "rls"]})
    s["base"]["controller"]["learning_rate"] = 1.5
    with pytest.raises(ConfigError) as err:
        expand(parse_sweep(s))
    msg = str(err.value)
    assert msg.startswith("base.controller.learning_rate:"), msg
    assert 'grid."controller.estimator"[1]' in msg


def test_bad_base_and_top_level():
    s = sweep({})
    s["base"]["plant"]["type"] = "boiler"
    with pytest.raises(ConfigError, match=r"^base\.plant\.type:"):
        parse_sweep(s)
    with pytest.raises(ConfigError, match=r"^runs: unknown key"):
        parse_sweep({"base": BASE, "runs": {}})
    with pytest.raises(ConfigError, match=r"^base: missing"):
        parse_sweep({"grid": {"seed": [0]}})


def test_cli_bad_grid_exits_2_and_leaves_nothing(tmp_path, capsys):
    f = tmp_path / "sweep.toml"
    f.write_text(textwrap.dedent("""
        [base]
        steps = 100
        [base.plant]
        type = "heat-exchanger"
        [base.reference]
        type = "reachable-steps"
        hold = 50
        [base.controller]
        estimator = "nlms"
        [grid]
        "controller.learning_rate" = [0.1, 0.5, 0.0]
        seed = [0, 1]
    """))
    out = tmp_path / "r.parquet"
    assert cli(["sweep", str(f), "--out", str(out), "--workers", "0"]) == 2
    err = capsys.readouterr().err
    assert 'grid."controller.learning_rate"[2]' in err
    assert "Traceback" not in err
    assert list(tmp_path.iterdir()) == [f]


def test_cli_bad_out_exits_2(tmp_path, capsys):
    f = tmp_path / "sweep.toml"
    f.write_text('[base]\nsteps = 10\n[base.plant]\ntype = "heat-exchanger"\n'
                 '[base.reference]\ntype = "reachable-steps"\nhold = 5\n')
    assert cli(["sweep", str(f), "--out", str(tmp_path / "r.csv")]) == 2
    assert "--out" in capsys.readouterr().err
    assert cli(["sweep", str(tmp_path / "missing.toml"), "--out",
                str(tmp_path / "r.parquet")]) == 2
