"""docs/api.md's examples run as written (doctest), in a scratch folder."""

import doctest
import os
from pathlib import Path

import pytest

DOC = Path(__file__).resolve().parents[1] / "docs" / "api.md"


def test_docs_api_examples_run(tmp_path):
    pytest.importorskip("control")
    pytest.importorskip("pandas")
    cwd = os.getcwd()
    os.chdir(tmp_path)                 # res.save("tank.mat") writes here
    try:
        result = doctest.testfile(str(DOC), module_relative=False, verbose=False,
                                  optionflags=doctest.ELLIPSIS | doctest.NORMALIZE_WHITESPACE)
    finally:
        os.chdir(cwd)
    assert result.attempted > 10
    assert result.failed == 0
    assert (tmp_path / "tank.mat").exists()
