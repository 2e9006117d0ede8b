"""Re-run the commands behind the figures quoted in README.md and docs/*.md, and compare.

    python benchmarks/check_docs.py            # every check (minutes: the full benchmarks)
    python benchmarks/check_docs.py --quick    # the checks marked quick (under a minute)
    python benchmarks/check_docs.py --list     # the markers found, without running anything

A figure in the docs is tied to the command that produced it by an HTML comment (invisible
in rendered Markdown) placed before the paragraph or table that quotes it::

    <!-- check: umodel simulate examples/heat_exchanger.toml --json
         | relative_rmse[0] = 0.032; relative_rmse[1] = 0.030 -->

* ``check:`` runs in the full mode only, ``check quick:`` in both modes.
* The first part is the command, run from the repository root: ``umodel`` is this Python's
  ``python -m umodel``, ``python`` is this Python, ``{tmp}`` a fresh temporary folder.
* ``| from PATH``: read the values from a file the command wrote (JSON), not from stdout.
* ``EXPR = FIGURE``: EXPR is read from the output (JSON keys with ``.`` and ``[i]``,
  arithmetic, ``median``, ``mean``, ``max``, ``min``, ``abs``, ``sum``, ``len``, and
  ``cell(TABLE, ROW, COLUMN)`` for a Markdown table in stdout: TABLE its index or the start
  of the heading above it, ROW the text of its first cell, COLUMN an index or a header;
  ``column(TABLE, COLUMN)`` its numbers as a list, ``column(TABLE, COLUMN, WHERE, VALUE)``
  those of the rows whose column WHERE reads VALUE; ``above(LIST, X)`` counts values > X;
  ``[c.x for c in out if c.y < 2]``, one ``for``, filters a list).
  FIGURE is the figure as printed; it must appear in the text the marker covers (down to
  the next marker or heading), and EXPR must agree with it to its printed digits
  (``0.032`` means 0.0315-0.0325, ``1.2e-4`` means 1.15e-4-1.25e-4, ``40%`` means 39.5-40.5).
  Markers stacked one right after the other share the text after the last of them, so
  one table can quote several commands.
* ``EXPR`` holding a comparison (``lossless_max_abs_deviation < 1e-15``) must be true.
* ``runs``: the command must succeed (exit status 0), e.g. ``python -m doctest FILE.md``
  for the ``>>>`` examples of a page.
* ``table``: the first table the marker covers equals a table of the command's stdout
  with the same header, row by row (rows matched by their first cell, every row present),
  each number to its printed digits; ``tables``: every table it covers, in order, against
  the output's tables in order.

Timing figures depend on the machine and its load; they are marked

    <!-- timing: python benchmarks/realtime_bench.py --duration 10 -->

and checked for the command's presence only: the script or sub-command exists and every
``--option`` of the line is one its ``--help`` lists. Their values are not compared.

Exit status 0 when every check passes, 1 with one line per disagreement
(``file:line: EXPR: quoted 0.850, measured 0.820 (COMMAND)``), 2 on a malformed marker.
"""

from __future__ import annotations

import argparse
import ast
import hashlib
import json
import math
import os
import re
import shlex
import shutil
import subprocess
import sys
import tempfile
import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

MARKER = re.compile(r"<!--\s*(check quick|check|timing)\s*:(.*?)-->", re.S)
NUMBER = re.compile(r"[-+]?(?:\d{1,3}(?:,\d{3})+|\d+)(?:\.\d+)?(?:[eE][-+]?\d+)?")
FIGURE = re.compile(r"^[-+]?(?:\d{1,3}(?:,\d{3})+|\d+)(?:\.(\d+))?(?:[eE]([-+]?\d+))?%?$")


class MarkerError(Exception):
    """A marker that cannot be read (exit status 2)."""


# --------------------------------------------------------------------------- parsing

@dataclass
class Read:
    expr: str
    quoted: str | None = None          # the figure as printed; None: a comparison


@dataclass
class Check:
    path: str                          # file, relative to the repository root
    line: int                          # line of the marker
    kind: str                          # "check", "check quick", "timing"
    command: str
    source: str | None = None          # "from PATH"
    reads: list[Read] = field(default_factory=list)
    tables: str | None = None          # None, "table" or "tables"
    runs: bool = False                 # "runs": the command must succeed
    scope: str = ""                    # text the marker covers
    rest: str = ""                     # text down to the next marker ("tables")

    @property
    def quick(self) -> bool:
        return self.kind != "check"

    def where(self) -> str:
        return f"{self.path}:{self.line}"


def parse_figure(text: str) -> tuple[float, float]:
    """The value of a printed figure and half a unit of its last printed digit.

    >>> parse_figure("0.032")
    (0.032, 0.0005)
    >>> parse_figure("1.2e-4")[1] == 0.5e-5
    True
    >>> parse_figure("1,000")
    (1000.0, 0.5)
    """
    m = FIGURE.match(text.strip())
    if not m:
        raise MarkerError(f"{text!r} is not a figure (digits, optional decimals, exponent, %)")
    decimals = len(m.group(1) or "")
    exponent = int(m.group(2) or 0)
    value = float(text.strip().rstrip("%").replace(",", ""))
    return value, 0.5 * 10.0 ** (exponent - decimals)


def agrees(quoted: str, measured: float) -> bool:
    value, half = parse_figure(quoted)
    if measured is None or not math.isfinite(measured):
        return False
    return abs(measured - value) <= half * (1 + 1e-9) + 1e-12 * abs(value)


def _contains_figure(text: str, figure: str) -> bool:
    pat = r"(?<![\d.])" + re.escape(figure) + r"(?![\d]|\.\d)"
    return re.search(pat, text) is not None


def _split_bars(body: str) -> list[str]:
    """Split a marker's body at ``|`` outside quotes."""
    parts, cur, quote = [], [], None
    for ch in body:
        if quote:
            quote = None if ch == quote else quote
        elif ch in "'\"":
            quote = ch
        elif ch == "|":
            parts.append("".join(cur).strip())
            cur = []
            continue
        cur.append(ch)
    parts.append("".join(cur).strip())
    return parts


def parse_doc(path: str, text: str) -> list[Check]:
    """Every marker of one document, with the text each one covers."""
    checks = []
    for m in MARKER.finditer(text):
        line = text.count("\n", 0, m.start()) + 1
        body = m.group(2).strip()
        parts = _split_bars(body)
        kind = m.group(1)
        c = Check(path, line, kind, " ".join(parts[0].split()))
        if not c.command:
            raise MarkerError(f"{path}:{line}: marker without a command")
        if kind == "timing":
            if len(parts) > 1:
                raise MarkerError(f"{path}:{line}: a timing marker names a command only")
            checks.append(c)
            continue
        for part in parts[1:]:
            if part.startswith("from "):
                c.source = part[5:].strip()
                continue
            for item in re.split(r"[;\n]", part):
                item = item.strip()
                if not item:
                    continue
                if item in ("table", "tables"):
                    c.tables = item
                    continue
                if item == "runs":
                    c.runs = True
                    continue
                expr, eq, quoted = item.rpartition("=")
                if eq and not expr.endswith(("=", "<", ">", "!")):
                    parse_figure(quoted.strip())   # malformed figures fail at parse time
                    c.reads.append(Read(expr.strip(), quoted.strip()))
                else:
                    c.reads.append(Read(item))
                _compile(c.reads[-1].expr, f"{path}:{line}")
        if not c.reads and not c.tables and not c.runs:
            raise MarkerError(f"{path}:{line}: a check marker needs '| EXPR = FIGURE', "
                              f"'| table' or '| runs'")
        # scope: after the comment (and the markers stacked right after it), down to the
        # next marker or heading
        pos = m.end()
        while True:
            nxt = MARKER.match(text[pos:].lstrip())
            if not nxt:
                break
            pos += len(text[pos:]) - len(text[pos:].lstrip()) + nxt.end()
        following = text[pos:].split("\n")[1:]
        scope, rest, in_scope = [], [], True
        for ln in following:
            if ln.lstrip().startswith("<!--"):
                break
            if ln.lstrip().startswith("#"):
                in_scope = False
            if in_scope:
                scope.append(ln)
            rest.append(ln)
        c.scope, c.rest = "\n".join(scope), "\n".join(rest)
        for r in c.reads:
            if r.quoted is not None and not _contains_figure(c.scope, r.quoted):
                raise MarkerError(f"{c.where()}: figure {r.quoted} ({r.expr}) is not in the "
                                  f"text the marker covers")
        checks.append(c)
    return checks


# --------------------------------------------------------------------------- tables

def md_tables(text: str) -> list[dict]:
    """Markdown tables of a text: ``{"heading", "header", "rows"}`` each."""
    tables, heading, cur = [], "", None
    for ln in text.splitlines():
        s = ln.strip()
        if s.startswith("#"):
            heading = s.lstrip("#").strip()
        if s.startswith("|") and s.endswith("|"):
            cells = [x.strip() for x in s[1:-1].split("|")]
            if cur is None:
                cur = {"heading": heading, "header": cells, "rows": []}
                tables.append(cur)
            elif all(re.fullmatch(r":?-{3,}:?", x) for x in cells):
                continue
            else:
                cur["rows"].append(cells)
        else:
            cur = None
    return tables


def _norm(cell: str) -> str:
    return " ".join(cell.replace("**", "").split())


def compare_cells(doc: str, out: str) -> str | None:
    """None when a doc cell agrees with an output cell, else why not."""
    dn, on = NUMBER.findall(doc), NUMBER.findall(out)
    if NUMBER.sub("#", _norm(doc)) != NUMBER.sub("#", _norm(out)) or len(dn) != len(on):
        return f"quoted {doc!r}, measured {out!r}"
    for d, o in zip(dn, on):
        if not agrees(d, float(o.replace(",", ""))):
            return f"quoted {doc!r}, measured {out!r}"
    return None


def compare_tables(doc: dict, out: dict) -> list[str]:
    if [_norm(h) for h in doc["header"]] != [_norm(h) for h in out["header"]]:
        return [f"header {doc['header']} is not the output's {out['header']}"]
    errs = []
    rows = {_norm(r[0]): r for r in out["rows"]}
    seen = set()
    for r in doc["rows"]:
        key = _norm(r[0])
        seen.add(key)
        if key not in rows:
            errs.append(f"row {r[0]!r} is not in the output")
            continue
        for h, d, o in zip(doc["header"], r, rows[key]):
            why = compare_cells(d, o)
            if why:
                errs.append(f"row {r[0]!r}, column {h!r}: {why}")
    for key in rows:
        if key not in seen:
            errs.append(f"output row {key!r} is missing")
    return errs


# --------------------------------------------------------------------------- expressions

_FUNCS = {
    "abs": abs, "len": len, "sum": sum, "round": round,
    "max": lambda *a: max(*a) if len(a) > 1 else max(a[0]),
    "min": lambda *a: min(*a) if len(a) > 1 else min(a[0]),
}


def _median(xs):
    xs = sorted(float(x) for x in xs if x is not None)
    n = len(xs)
    return xs[n // 2] if n % 2 else 0.5 * (xs[n // 2 - 1] + xs[n // 2])


_FUNCS["median"] = _median
_FUNCS["mean"] = lambda xs: sum(xs) / len(xs)
_FUNCS["above"] = lambda xs, t: sum(1 for x in xs if x is not None and x > t)

_BIN = {ast.Add: lambda a, b: a + b, ast.Sub: lambda a, b: a - b,
        ast.Mult: lambda a, b: a * b, ast.Div: lambda a, b: a / b,
        ast.Pow: lambda a, b: a ** b}
_CMP = {ast.Lt: lambda a, b: a < b, ast.LtE: lambda a, b: a <= b,
        ast.Gt: lambda a, b: a > b, ast.GtE: lambda a, b: a >= b,
        ast.Eq: lambda a, b: a == b, ast.NotEq: lambda a, b: a != b}


def _compile(expr: str, where: str) -> ast.AST:
    try:
        return ast.parse(expr, mode="eval").body
    except SyntaxError:
        raise MarkerError(f"{where}: cannot read the expression {expr!r}") from None


def evaluate(expr: str, data, tables: list[dict]):
    """Evaluate a read expression over JSON data and Markdown tables (no Python eval)."""

    def cell(table, row, col):
        if isinstance(table, int):
            t = tables[table]
        else:
            t = next((t for t in tables if t["heading"].startswith(table)), None)
            if t is None:
                raise KeyError(f"no table under a heading starting {table!r}")
        r = next((r for r in t["rows"] if _norm(r[0]) == _norm(str(row))), None)
        if r is None:
            raise KeyError(f"no row {row!r}")
        if not isinstance(col, int):
            col = [_norm(h) for h in t["header"]].index(_norm(col))
        nums = NUMBER.findall(r[col])
        if len(nums) != 1:
            raise ValueError(f"cell {r[col]!r} does not hold one number")
        return float(nums[0].replace(",", ""))

    def column(table, col, where=None, equals=None):
        t = tables[table] if isinstance(table, int) else next(
            t for t in tables if t["heading"].startswith(table))
        heads = [_norm(h) for h in t["header"]]
        j = col if isinstance(col, int) else heads.index(_norm(col))
        k = None if where is None else (where if isinstance(where, int)
                                        else heads.index(_norm(where)))
        return [float(NUMBER.findall(r[j])[0].replace(",", "")) for r in t["rows"]
                if k is None or _norm(r[k]) == _norm(str(equals))]

    def ev(n, local=None):
        local = local or {}
        if isinstance(n, ast.Constant):
            return n.value
        if isinstance(n, ast.Name):
            if n.id in local:
                return local[n.id]
            if n.id == "cell":
                return cell
            if n.id == "column":
                return column
            if n.id in _FUNCS:
                return _FUNCS[n.id]
            if n.id == "out":
                return data
            if isinstance(data, dict) and n.id in data:
                return data[n.id]
            raise KeyError(n.id)
        if isinstance(n, ast.Attribute):
            return ev(n.value, local)[n.attr]
        if isinstance(n, ast.Subscript):
            v, k = ev(n.value, local), n.slice
            if isinstance(k, ast.Slice):
                return v[slice(*(None if x is None else ev(x, local)
                                 for x in (k.lower, k.upper, k.step)))]
            return v[ev(k, local)]
        if isinstance(n, ast.BinOp) and type(n.op) in _BIN:
            return _BIN[type(n.op)](ev(n.left, local), ev(n.right, local))
        if isinstance(n, ast.UnaryOp) and isinstance(n.op, (ast.USub, ast.UAdd)):
            v = ev(n.operand, local)
            return -v if isinstance(n.op, ast.USub) else v
        if isinstance(n, ast.Compare):
            left = ev(n.left, local)
            for op, right in zip(n.ops, n.comparators):
                r = ev(right, local)
                if type(op) not in _CMP or not _CMP[type(op)](left, r):
                    return False
                left = r
            return True
        if isinstance(n, ast.Call) and not n.keywords:
            return ev(n.func, local)(*[ev(a, local) for a in n.args])
        if (isinstance(n, ast.ListComp) and len(n.generators) == 1
                and isinstance(n.generators[0].target, ast.Name)):
            g = n.generators[0]
            res = []
            for item in ev(g.iter, local):
                inner = {**local, g.target.id: item}
                if all(ev(c, inner) for c in g.ifs):
                    res.append(ev(n.elt, inner))
            return res
        if isinstance(n, ast.BoolOp):
            vals = [ev(v, local) for v in n.values]
            return all(vals) if isinstance(n.op, ast.And) else any(vals)
        if isinstance(n, (ast.List, ast.Tuple)):
            return [ev(x, local) for x in n.elts]
        raise ValueError(f"{ast.dump(n)[:40]}... is not allowed in a read expression")

    return ev(ast.parse(expr, mode="eval").body)


# --------------------------------------------------------------------------- running

def argv_of(command: str, tmp: str) -> list[str]:
    words = shlex.split(command.replace("{tmp}", tmp))
    if words[0] == "umodel":
        return [sys.executable, "-m", "umodel", *words[1:]]
    if words[0] == "python":
        return [sys.executable, *words[1:]]
    raise MarkerError(f"command {command!r}: start it with 'umodel' or 'python'")


@dataclass
class Output:
    returncode: int
    stdout: str
    stderr: str
    tmp: str
    seconds: float


def _env():
    env = dict(os.environ)
    env["PYTHONPATH"] = str(ROOT) + (os.pathsep + env["PYTHONPATH"]
                                     if env.get("PYTHONPATH") else "")
    return env


def run_command(command: str, cache: Path | None) -> Output:
    key = hashlib.sha256(command.encode()).hexdigest()[:16]
    if cache is not None and (cache / key / "result.json").exists():
        meta = json.loads((cache / key / "result.json").read_text())
        return Output(meta["returncode"], meta["stdout"], meta["stderr"],
                      str(cache / key / "tmp"), meta["seconds"])
    tmp = tempfile.mkdtemp(prefix="check-docs-")
    t0 = time.perf_counter()
    p = subprocess.run(argv_of(command, tmp), cwd=ROOT, env=_env(), capture_output=True,
                       text=True, stdin=subprocess.DEVNULL)
    out = Output(p.returncode, p.stdout, p.stderr, tmp, time.perf_counter() - t0)
    if cache is not None and p.returncode == 0:
        d = cache / key
        d.mkdir(parents=True, exist_ok=True)
        shutil.copytree(tmp, d / "tmp", dirs_exist_ok=True)
        (d / "result.json").write_text(json.dumps(
            {"command": command, "returncode": p.returncode, "stdout": p.stdout,
             "stderr": p.stderr, "seconds": out.seconds}))
        shutil.rmtree(tmp, ignore_errors=True)
        out.tmp = str(d / "tmp")
    return out


def _help_argv(command: str) -> list[str]:
    words = shlex.split(command)
    if words[0] == "umodel":
        sub = [w for w in words[1:2] if not w.startswith("-")]
        return [sys.executable, "-m", "umodel", *sub, "--help"]
    if words[0] == "python" and len(words) > 2 and words[1] == "-m":
        return [sys.executable, "-m", words[2], "--help"]
    if words[0] == "python":
        return [sys.executable, words[1], "--help"]
    raise MarkerError(f"command {command!r}: start it with 'umodel' or 'python'")


def check_timing(c: Check) -> list[str]:
    words = shlex.split(c.command)
    if words[0] == "python" and len(words) > 1 and not words[1].startswith("-"):
        if not (ROOT / words[1]).is_file():
            return [f"{c.where()}: {words[1]} does not exist ({c.command})"]
    p = subprocess.run(_help_argv(c.command), cwd=ROOT, env=_env(), capture_output=True,
                       text=True, stdin=subprocess.DEVNULL)
    if p.returncode != 0:
        last = (p.stderr.strip().splitlines() or [""])[-1]
        return [f"{c.where()}: '{c.command}' has no --help: {last}"]
    errs = []
    for w in words:
        opt = w.split("=")[0]
        if opt.startswith("--") and not re.search(re.escape(opt) + r"(?![\w-])", p.stdout):
            errs.append(f"{c.where()}: option {opt} is not in the --help of '{c.command}'")
    return errs


def check_values(c: Check, out: Output) -> list[str]:
    tag = f"({c.command})"
    if out.returncode != 0:
        last = ((out.stderr.strip() or out.stdout.strip()).splitlines() or ["no output"])[-1]
        return [f"{c.where()}: command failed with exit status {out.returncode}: {last} {tag}"]
    errs = []
    tables = md_tables(out.stdout)
    data = None
    if c.reads:
        try:
            if c.source:
                data = json.loads(Path(c.source.replace("{tmp}", out.tmp)).read_text())
            elif out.stdout.lstrip().startswith(("{", "[")):
                data = json.loads(out.stdout)
        except (OSError, ValueError) as e:
            return [f"{c.where()}: cannot read the output as JSON: {e} {tag}"]
    for r in c.reads:
        try:
            v = evaluate(r.expr, data, tables)
        except (KeyError, IndexError, TypeError, ValueError, ZeroDivisionError) as e:
            errs.append(f"{c.where()}: {r.expr}: not in the output ({e!r}) {tag}")
            continue
        if r.quoted is None:
            if v is not True:
                errs.append(f"{c.where()}: {r.expr}: false {tag}")
        elif isinstance(v, bool) or not isinstance(v, (int, float)):
            errs.append(f"{c.where()}: {r.expr}: not a number ({v!r}) {tag}")
        elif not agrees(r.quoted, v):
            errs.append(f"{c.where()}: {r.expr}: quoted {r.quoted}, measured "
                        f"{_shown(r.quoted, v)} {tag}")
    if c.tables:
        doc_tables = md_tables(c.scope if c.tables == "table" else c.rest)
        if not doc_tables:
            errs.append(f"{c.where()}: no table after the marker")
        pairs = []
        if c.tables == "table":
            d = doc_tables[:1]
            match = [t for t in tables if [_norm(h) for h in t["header"]]
                     == [_norm(h) for h in d[0]["header"]]] if d else []
            if d and not match:
                errs.append(f"{c.where()}: the output has no table with the header "
                            f"{d[0]['header']} {tag}")
            pairs = list(zip(d, match[:1]))
        else:
            if len(doc_tables) != len(tables):
                errs.append(f"{c.where()}: {len(doc_tables)} tables, the output has "
                            f"{len(tables)} {tag}")
            pairs = list(zip(doc_tables, tables))
        for i, (d, o) in enumerate(pairs):
            errs += [f"{c.where()}: table {i + 1}: {e} {tag}" for e in compare_tables(d, o)]
    return errs


def _shown(quoted: str, v: float) -> str:
    """A measured value printed as the quoted figure is, and with four significant digits."""
    m = FIGURE.match(quoted)
    if m.group(2) is None and "," not in quoted:
        d = len(m.group(1) or "")
        return f"{v:.{d}f}" + (f" ({v:.4g})" if d < 4 else "")
    return f"{v:.4g}"


def doc_files() -> list[Path]:
    return [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]


def collect(files) -> list[Check]:
    checks = []
    for f in files:
        rel = str(Path(f).resolve().relative_to(ROOT)) if Path(f).resolve().is_relative_to(
            ROOT) else str(f)
        checks += parse_doc(rel, Path(f).read_text())
    return checks


def run_checks(checks: list[Check], jobs: int = 2, cache: Path | None = None,
               log=print) -> list[str]:
    commands = sorted({c.command for c in checks if c.kind != "timing"})
    timings = [c for c in checks if c.kind == "timing"]
    with ThreadPoolExecutor(max(1, jobs)) as ex:
        futs = {cmd: ex.submit(run_command, cmd, cache) for cmd in commands}
        tfuts = [ex.submit(check_timing, c) for c in timings]
        outputs = {}
        for cmd, f in futs.items():
            outputs[cmd] = f.result()
            log(f"ran {cmd} ({outputs[cmd].seconds:.1f} s)")
        errs = [e for f in tfuts for e in f.result()]
    for c in checks:
        if c.kind != "timing":
            errs += check_values(c, outputs[c.command])
    if cache is None:
        for o in outputs.values():
            shutil.rmtree(o.tmp, ignore_errors=True)
    return errs


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("files", nargs="*", type=Path,
                    help="documents to check (default: README.md and docs/*.md)")
    ap.add_argument("--quick", action="store_true",
                    help="only the 'check quick' and 'timing' markers")
    ap.add_argument("--list", action="store_true", help="list the markers and stop")
    ap.add_argument("--jobs", type=int, default=2, help="commands run at once (default 2)")
    ap.add_argument("--cache", type=Path, metavar="DIR",
                    help="keep each command's output in DIR and reuse it on the next call "
                         "(for editing text; delete DIR to measure again)")
    a = ap.parse_args(argv)
    t0 = time.perf_counter()
    try:
        checks = collect(a.files or doc_files())
    except (MarkerError, OSError) as e:
        print(f"check_docs: error: {e}", file=sys.stderr)
        return 2
    if a.quick:
        checks = [c for c in checks if c.quick]
    if a.list:
        for c in checks:
            n = len(c.reads) + (len(md_tables(c.scope)) if c.tables else 0)
            print(f"{c.where()}: {c.kind}: {c.command} ({n} reads)")
        return 0
    try:
        errs = run_checks(checks, a.jobs, a.cache,
                          log=lambda s: print(s, file=sys.stderr))
    except MarkerError as e:
        print(f"check_docs: error: {e}", file=sys.stderr)
        return 2
    nread = sum(len(c.reads) + bool(c.tables) + c.runs for c in checks)
    for e in errs:
        print(e)
    print(f"check_docs: {len(checks)} markers, {nread} reads, {len(errs)} disagreements "
          f"({time.perf_counter() - t0:.0f} s)", file=sys.stderr)
    return 1 if errs else 0


if __name__ == "__main__":
    sys.exit(main())
