"""The package's layers run one way: no module imports a folder above its own (README,
Layout). Lazy imports inside functions count too."""

import re
from pathlib import Path

PKG = Path(__file__).resolve().parents[1] / "umodel"

#: the folders (and top-level modules) from the bottom up, as the README draws them
ORDER = ["_jitcache", "errors", "params", "numeric", "model", "estimation", "inversion", "analysis", "plants",
         "signals", "control", "simulation", "tuning", "fast", "config", "engine",
         "experiments", "sweep", "realtime", "perf", "cli"]
RANK = {name: i for i, name in enumerate(ORDER)}


def _names(listed: str):
    """The names of an import list, ``a, b as c`` -> ``a, b``."""
    return [n.split(" as ")[0].strip() for n in listed.split(",") if n.strip()]


def _imports(path: Path):
    """Top-level umodel folders and modules that ``path`` imports: ``from ..folder import``,
    ``from .. import folder`` (the names are the folders), ``from umodel import folder``
    and ``import umodel.folder``, at module level or inside functions."""
    parts = path.relative_to(PKG).parts
    depth = len(parts) - 1
    text = path.read_text()
    names = r"\(?\s*([\w\s,]+?)\s*\)?\s*(?:#.*)?$"
    for m in re.finditer(r"^\s*from (\.+)([A-Za-z_][\w.]*)? import " + names, text, re.M):
        dots, mod = m.group(1), m.group(2) or ""
        if len(dots) != depth + 1:
            continue
        if mod:                                   # from ..folder import x
            yield mod.split(".")[0]
        else:                                     # from .. import folder, other
            yield from _names(m.group(3))
    for m in re.finditer(r"^\s*from umodel import " + names, text, re.M):
        yield from _names(m.group(1))
    for m in re.finditer(r"^\s*(?:from|import) umodel\.([A-Za-z_]\w*)", text, re.M):
        yield m.group(1)


def test_no_import_runs_against_the_layers():
    wrong = []
    for path in PKG.rglob("*.py"):
        own = path.relative_to(PKG).parts[0].removesuffix(".py")
        if own not in RANK:
            continue
        for target in _imports(path):
            if target in RANK and RANK[target] > RANK[own]:
                wrong.append(f"{path.relative_to(PKG)} imports {target}")
    assert not wrong, "\n".join(sorted(wrong))


def test_every_folder_is_placed():
    """A new folder must take its place in ORDER (and in the README's drawing)."""
    folders = {p.name for p in PKG.iterdir() if p.is_dir() and (p / "__init__.py").exists()}
    assert folders <= set(RANK), folders - set(RANK)


def test_only_the_config_layer_and_above_speak_of_key_paths():
    """Below ``config`` the library raises domain errors (ParameterError("ArmParams.l1",
    ...), DimensionError, UnreachableError ...); ``umodel.config`` turns them into the key
    paths of a run file (ConfigError("plant.l1", ...)), and the layers above it raise
    ConfigError for their own options. ``errors.py`` only defines the class."""
    wrong = []
    for path in PKG.rglob("*.py"):
        own = path.relative_to(PKG).parts[0].removesuffix(".py")
        if own not in RANK or own == "errors" or RANK[own] >= RANK["config"]:
            continue
        for n, line in enumerate(path.read_text().splitlines(), 1):
            if re.search(r"\bConfigError\b", line):
                wrong.append(f"{path.relative_to(PKG)}:{n}: {line.strip()}")
    assert not wrong, "\n".join(sorted(wrong))
