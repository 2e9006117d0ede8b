"""The values side of the docs check (:mod:`check_docs`): printed figures and their
precision, Markdown tables, and the small expression language of the markers."""

from __future__ import annotations

import ast
import math
import re

NUMBER = re.compile(r"[-+]?(?:\d{1,3}(?:,\d{3})+|\d+)(?:\.\d+)?(?:[eE][-+]?\d+)?")
FIGURE = re.compile(r"^[-+]?(?:\d{1,3}(?:,\d{3})+|\d+)(?:\.(\d+))?(?:[eE]([-+]?\d+))?%?$")


class MarkerError(Exception):
    """A marker that cannot be read (exit status 2)."""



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


def norm_cell(cell: str) -> str:
    return " ".join(cell.replace("**", "").split())


def compare_cells(doc: str, out: str) -> str | None:
    """None when a doc cell agrees with an output cell, else why not."""
    dn, on = NUMBER.findall(doc), NUMBER.findall(out)
    if NUMBER.sub("#", norm_cell(doc)) != NUMBER.sub("#", norm_cell(out)) or len(dn) != len(on):
        return f"quoted {doc!r}, measured {out!r}"
    for d, o in zip(dn, on):
        if not agrees(d, float(o.replace(",", ""))):
            return f"quoted {doc!r}, measured {out!r}"
    return None


def _row_keys(rows) -> list:
    """Each row's key: its first cell, and, where first cells repeat (a plant's rows, one
    per seed), which of the rows with that first cell it is."""
    seen: dict = {}
    keys = []
    for r in rows:
        k = norm_cell(r[0])
        keys.append(k if k not in seen else f"{k} #{seen[k] + 1}")
        seen[k] = seen.get(k, 0) + 1
    return keys


def compare_tables(doc: dict, out: dict) -> list[str]:
    if [norm_cell(h) for h in doc["header"]] != [norm_cell(h) for h in out["header"]]:
        return [f"header {doc['header']} is not the output's {out['header']}"]
    errs = []
    rows = dict(zip(_row_keys(out["rows"]), out["rows"]))
    seen = set()
    for key, r in zip(_row_keys(doc["rows"]), doc["rows"]):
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


def compile_expr(expr: str, where: str) -> ast.AST:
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
        r = next((r for r in t["rows"] if norm_cell(r[0]) == norm_cell(str(row))), None)
        if r is None:
            raise KeyError(f"no row {row!r}")
        if not isinstance(col, int):
            col = [norm_cell(h) for h in t["header"]].index(norm_cell(col))
        nums = NUMBER.findall(r[col])
        if len(nums) != 1:
            raise ValueError(f"cell {r[col]!r} does not hold one number")
        return float(nums[0].replace(",", ""))

    def column(table, col, where=None, equals=None):
        t = tables[table] if isinstance(table, int) else next(
            t for t in tables if t["heading"].startswith(table))
        heads = [norm_cell(h) for h in t["header"]]
        j = col if isinstance(col, int) else heads.index(norm_cell(col))
        k = None if where is None else (where if isinstance(where, int)
                                        else heads.index(norm_cell(where)))
        # a cell without a number ("-": not computed) reads None and keeps its row's
        # place: median skips it, and arithmetic, max and min on it fail loudly
        return [float(m.group(0).replace(",", "")) if (m := NUMBER.search(r[j])) else None
                for r in t["rows"] if k is None or norm_cell(r[k]) == norm_cell(str(equals))]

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
