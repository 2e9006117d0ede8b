"""The docs check (benchmarks/check_docs.py): its reader on small fake documents, and the
quick mode on the repository's own README.md and docs/*.md."""

from __future__ import annotations

import importlib.util
import json
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
_spec = importlib.util.spec_from_file_location("check_docs", ROOT / "benchmarks" / "check_docs.py")
cd = importlib.util.module_from_spec(_spec)
sys.modules["check_docs"] = cd         # dataclasses look their module up
_spec.loader.exec_module(cd)


def _json_command(obj) -> str:
    # a command whose stdout is this JSON object, quoted for the marker
    return "python -c " + json.dumps(f"import json; print(json.dumps({obj!r}))")


DATA = {"rmse": [0.8198, 2.817], "run": {"dev": 5.5e-16, "steps": 1999}}


def _doc(rmse0: str, rmse1: str) -> str:
    return (f"# Result\n\n<!-- check: {_json_command(DATA)}\n"
            f"     | rmse[0] = {rmse0}; rmse[1] = {rmse1}; run.dev < 1e-15;"
            f" run.steps = 1999 -->\n"
            f"RMSE {rmse0} and {rmse1} over 1999 updates.\n")


def _errors(text: str) -> list[str]:
    checks = cd.parse_doc("fake.md", text)
    return cd.run_checks(checks, jobs=1, log=lambda s: None)


def test_right_figures_pass():
    assert _errors(_doc("0.820", "2.82")) == []


def test_stale_figure_fails_with_file_line_quoted_and_measured():
    errs = _errors(_doc("0.850", "2.45"))
    assert len(errs) == 2
    assert errs[0].startswith("fake.md:3: rmse[0]: quoted 0.850, measured 0.820")
    assert "quoted 2.45, measured 2.82" in errs[1]


def test_printed_digits_set_the_tolerance():
    # 0.8198 is 0.820 to three decimals and 0.82 to two, but not 0.819
    assert cd.agrees("0.820", 0.8198) and cd.agrees("0.82", 0.8198)
    assert not cd.agrees("0.819", 0.8198)
    assert cd.agrees("0.8", 0.84) and not cd.agrees("0.8", 0.86)
    assert cd.agrees("1.2e-4", 1.24e-4) and not cd.agrees("1.2e-4", 1.26e-4)
    assert cd.agrees("40%", 40.4) and not cd.agrees("40%", 40.6)
    assert not cd.agrees("1.0", float("nan"))


def test_false_comparison_fails():
    text = f"<!-- check: {_json_command(DATA)} | run.dev < 1e-17 -->\ntext\n"
    errs = _errors(text)
    assert len(errs) == 1 and "run.dev < 1e-17: false" in errs[0]


def test_figure_missing_from_the_text_is_a_marker_error():
    text = f"<!-- check: {_json_command(DATA)} | rmse[0] = 0.820 -->\nRMSE 0.82.\n"
    with pytest.raises(cd.MarkerError, match="0.820"):
        cd.parse_doc("fake.md", text)


def _table_command(cell: str) -> str:
    table = f"## default: x\\n\\n| seed | y1 |\\n|---:|---:|\\n| 0 | {cell} |\\n| 1 | 0.038 |"
    return f'python -c "print(\'{table}\')"'


def test_table_cell_by_cell():
    doc = ("<!-- check: {cmd} | table; cell(\"default\", 1, \"y1\") = 0.038 -->\n"
           "| seed | y1 |\n|---:|---:|\n| 0 | 0.032 |\n| 1 | 0.038 |\n")
    assert _errors(doc.format(cmd=_table_command("0.032"))) == []
    errs = _errors(doc.format(cmd=_table_command("0.031")))
    assert len(errs) == 1 and "row '0', column 'y1': quoted '0.032', measured '0.031'" in errs[0]


def test_table_missing_row_fails():
    doc = ("<!-- check: {cmd} | table -->\n"
           "| seed | y1 |\n|---:|---:|\n| 0 | 0.032 |\n")
    errs = _errors(doc.format(cmd=_table_command("0.032")))
    assert len(errs) == 1 and "output row '1' is missing" in errs[0]


def test_table_rows_with_a_repeated_first_cell_match_in_order():
    """A plant's rows, one per seed, share their first cell: the k-th of them is compared
    with the output's k-th (so a swapped pair of rows is a disagreement)."""
    out = "| plant | seed | y |\n|---|---:|---:|\n| a | 0 | 0.10 |\n| a | 1 | 0.20 |\n"
    cmd = "python -c " + json.dumps(f"print({out!r})")
    same = f"<!-- check: {cmd} | table -->\n" + out
    assert _errors(same) == []
    swapped = (f"<!-- check: {cmd} | table -->\n"
               "| plant | seed | y |\n|---|---:|---:|\n| a | 1 | 0.20 |\n| a | 0 | 0.10 |\n")
    errs = _errors(swapped)
    assert len(errs) == 4 and all("row 'a'" in e for e in errs)


def test_timing_marker_checks_the_options_only():
    good = cd.parse_doc("f.md", "<!-- timing: python benchmarks/sweep_bench.py --runs 40 -->\n")
    bad = cd.parse_doc("f.md", "<!-- timing: python benchmarks/sweep_bench.py --rnus 40 -->\n")
    gone = cd.parse_doc("f.md", "<!-- timing: python benchmarks/no_such.py -->\n")
    assert cd.check_timing(good[0]) == []
    assert "option --rnus" in cd.check_timing(bad[0])[0]
    assert "does not exist" in cd.check_timing(gone[0])[0]


def test_failing_command_is_reported():
    errs = _errors('<!-- check: python -c "import sys; sys.exit(3)" | x = 1 -->\nx is 1\n')
    assert len(errs) == 1 and "exit status 3" in errs[0]


def test_quick_mode_on_the_repository_docs():
    # what CI runs: the figures of the quick markers in README.md and docs/*.md are current
    p = subprocess.run([sys.executable, str(ROOT / "benchmarks" / "check_docs.py"), "--quick"],
                       cwd=ROOT, capture_output=True, text=True, timeout=1800)
    assert p.returncode == 0, p.stdout + p.stderr[-2000:]
    assert "0 disagreements" in p.stderr


def test_stacked_markers_share_the_table_below():
    a = _json_command({"x": [0.5]})
    b = _json_command({"y": [2.25]})
    doc = (f"<!-- check: {a} | x[0] = 0.50 -->\n<!-- check: {b} | y[0] = 2.3 -->\n"
           "| x | y |\n|---|---|\n| 0.50 | 2.3 |\n")
    checks = cd.parse_doc("fake.md", doc)
    assert len(checks) == 2 and all("| 0.50 | 2.3 |" in c.scope for c in checks)
    assert cd.run_checks(checks, jobs=1, log=lambda s: None) == []


def test_filtered_list_reads():
    cells = [{"lr": 0.5, "rel": 0.03, "div": 0}, {"lr": 3.0, "rel": 0.3, "div": 7}]
    assert cd.evaluate("max([c.rel for c in out if c.lr <= 1.9])", cells, []) == 0.03
    assert cd.evaluate("sum([c.div for c in out if c.lr == 3.0])", cells, []) == 7
    with pytest.raises(KeyError):
        cd.evaluate("__import__('os')", cells, [])    # no Python eval: names are data


def test_column_keeps_the_place_of_a_cell_without_a_number():
    # a "-" cell (not computed) reads None, so index k still names the k-th row; the
    # median leaves it out, and max() over it fails instead of guessing
    tables = cd.md_tables("| plant | a |\n|---|---|\n| p | 0.5 (2.0x) |\n| p | - |\n"
                          "| p | 0.25 |\n")
    assert cd.evaluate('column(0, "a", "plant", "p")', None, tables) == [0.5, None, 0.25]
    assert cd.evaluate('median(column(0, "a"))', None, tables) == 0.375
    with pytest.raises(TypeError):
        cd.evaluate('max(column(0, "a"))', None, tables)
