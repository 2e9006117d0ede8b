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
  with the same header, row by row (rows matched by their first cell, the k-th of rows
  with the same first cell with the output's k-th; every row present),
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
import hashlib
import json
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

sys.path.insert(0, str(Path(__file__).resolve().parent))
from docs_values import (FIGURE, MarkerError, agrees, compare_tables,  # noqa: E402
                         compile_expr, evaluate, md_tables, norm_cell, parse_figure)

MARKER = re.compile(r"<!--\s*(check quick|check|timing)\s*:(.*?)-->", re.S)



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
                compile_expr(c.reads[-1].expr, f"{path}:{line}")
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
            match = [t for t in tables if [norm_cell(h) for h in t["header"]]
                     == [norm_cell(h) for h in d[0]["header"]]] if d else []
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
