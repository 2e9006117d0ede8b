"""The ``Examples`` of the public entry points run as written (numpydoc doctests)."""

import doctest
import importlib

import pytest

MODULES = [
    "umodel.params",
    "umodel.numeric",
    "umodel.plants.base",
    "umodel.plants.function",
    "umodel.config.controllers",
    "umodel.simulation.closed_loop",
]


@pytest.mark.parametrize("name", MODULES)
def test_examples_run(name, tmp_path, monkeypatch):
    pytest.importorskip("control")
    monkeypatch.chdir(tmp_path)
    module = importlib.import_module(name)
    result = doctest.testmod(module, optionflags=doctest.ELLIPSIS | doctest.NORMALIZE_WHITESPACE)
    assert result.attempted > 0, f"{name} has no examples"
    assert result.failed == 0
