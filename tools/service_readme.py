"""Service READMEs in one shape, their mechanical parts generated from the code.

Every service (a console script `services.<name>.__main__:main` in pyproject.toml) has
`services/<name>/README.md` with the sections of `SECTIONS`. Five blocks in them, between
`<!-- generated:<block> -->` and `<!-- /generated -->`, are made from the code; everything else is
hand-written prose that this tool never touches:

- inputs / outputs: the keys the service's modules subscribe to and publish (`subscribe`,
  `on_message`, `subscribe_raw`, `publisher`, `publish`, `publish_raw`, `declare_token`), the
  argument followed through local names, `self.x`, loops, comprehensions, `bus.key(...)`,
  conditional expressions and `shared.keys` objects such as `LINK_ROUTES`, with the message type
  and delivery of shared/keys.py, the message's doc line, and the `if` the call sits under; for a
  service on `run_service`, what shared/runtime.py subscribes to and declares for it;
- config: every field of the config dataclass given to `run_service` (or the `add_argument`
  options of a service without one), nested dataclasses flattened with dotted names, with type,
  default, unit (the name's suffix: `_s`, `_m`, `_hz`, `_px`, `_ntu`, `_db_per_ntu`, ...; "wall"
  or "clock time" in the comment says which clock) and meaning (the field's trailing comment, else
  the comment block right above it);
- metrics: tests/deploy/metrics_scan.py's metrics defined in the service's modules, and in the
  modules they import;
- lifecycle: what `run_service` does on a bad config, a missing router, a signal, a crash.

`--check` also refuses a README without its sections, with placeholder prose, or whose prose names
a key (`nav/state`) that shared/keys.py does not have.

    python -m tools.service_readme --write [name ...]   # rewrite the blocks; a skeleton for a new service
    python -m tools.service_readme --check [name ...]   # exit 1 naming each README that is off, with a diff

It imports the service modules for their config classes (they do nothing at import time: no
session, no environment read) and reads everything else from the source.
"""

from __future__ import annotations

import argparse
import ast
import dataclasses
import difflib
import functools
import importlib
import inspect
import io
import json
import re
import sys
import tokenize
import tomllib
import types
import typing
from collections.abc import Iterator
from pathlib import Path
from typing import Any

REPO = Path(__file__).resolve().parents[1]

SECTIONS = ("What it is", "Inputs", "Outputs", "Config", "Metrics", "Failure behaviour")
BLOCKS = {
    "inputs": "Inputs",
    "outputs": "Outputs",
    "config": "Config",
    "metrics": "Metrics",
    "lifecycle": "Failure behaviour",
}
PLACEHOLDER = "(to be written)"
BLOCK_RE = re.compile(r"<!-- generated:(?P<name>[a-z_]+) -->\n(?P<body>.*?)<!-- /generated -->", re.S)

IN_CALLS = {"subscribe", "on_message", "subscribe_raw"}
OUT_CALLS = {"publisher", "publish", "publish_raw"}

# Unit suffixes of field names (the last `_` part), as the project spells them.
UNITS = {
    "s": "s",
    "ms": "ms",
    "us": "µs",
    "ns": "ns",
    "m": "m",
    "mm": "mm",
    "cm": "cm",
    "km": "km",
    "hz": "Hz",
    "khz": "kHz",
    "mhz": "MHz",
    "px": "px",
    "pixels": "px",
    "ntu": "NTU",
    "deg": "deg",
    "rad": "rad",
    "grad": "grad",
    "mps": "m/s",
    "mps2": "m/s²",
    "radps": "rad/s",
    "radps2": "rad/s²",
    "degps": "deg/s",
    "nm": "N·m",
    "kg": "kg",
    "kgpm3": "kg/m³",
    "hpa": "hPa",
    "pa": "Pa",
    "wh": "Wh",
    "ah": "Ah",
    "bytes": "bytes",
    "kb": "kB",
    "bps": "bit/s",
    "kbps": "kbit/s",
    "db": "dB",
    "pct": "%",
    "ppt": "‰",
    "dn": "DN",
    "chars": "characters",
    "steps": "steps",
}
# One-letter suffixes that are a unit only beside the word that says so (`rays_v` is no voltage).
CONTEXT_UNITS = {
    "v": ("V", {"battery", "voltage", "cell"}),
    "a": ("A", {"current", "battery"}),
    "c": ("°C", {"temperature", "temp"}),
    "n": ("N", {"force", "thrust"}),
}
TIME_UNITS = {"s", "ms", "us", "ns"}
NAMED_UNITS = {"fps": "frames/s"}


# --- the services ------------------------------------------------------------------------------


def service_names(root: Path = REPO) -> list[str]:
    """Every service with a console script `services.<name>.__main__:main`, sorted."""
    scripts = tomllib.loads((root / "pyproject.toml").read_text())["project"]["scripts"]
    names = set()
    for target in scripts.values():
        m = re.fullmatch(r"services\.(\w+)\.__main__:main", target)
        if m:
            names.add(m.group(1))
    return sorted(names)


def readme_path(name: str, root: Path = REPO) -> Path:
    return root / "services" / name / "README.md"


def _modules(name: str, root: Path) -> list[Path]:
    return sorted(p for p in (root / "services" / name).rglob("*.py") if "__pycache__" not in p.parts)


def _rel(path: Path, root: Path) -> str:
    return str(path.relative_to(root))


def _parse(path: Path) -> ast.Module:
    return _parse_cached(path, path.stat().st_mtime_ns)


@functools.cache
def _parse_cached(path: Path, mtime_ns: int) -> ast.Module:  # mtime_ns: part of the cache key only
    return ast.parse(path.read_text(), str(path))


# --- inputs and outputs: what the code subscribes to and publishes -----------------------------


@dataclasses.dataclass(frozen=True)
class Io:
    """One key a service reads or writes, as found in one module."""

    key: str  # the key template, e.g. uvla/{v}/nav/state
    name: str  # its shared/keys.py name, e.g. NAV_STATE ("" for a literal)
    message: str
    delivery: str
    route: str  # the topic's doc in shared/keys.py
    meaning: str  # the message's doc line
    when: str  # the condition around the call ("" = always)
    code: str  # module and call, e.g. service.py: subscribe


@functools.cache
def _doc_line(cls: type) -> str:
    """The first paragraph of a class's docstring, from its source (a dataclass makes one up)."""
    try:
        tree = _parse(Path(inspect.getsourcefile(cls) or ""))
    except (OSError, TypeError, SyntaxError):
        return ""
    for node in ast.walk(tree):
        if isinstance(node, ast.ClassDef) and node.name == cls.__name__:
            doc = ast.get_docstring(node) or ""
            return " ".join(doc.split("\n\n")[0].split())
    return ""


class _Scope:
    """Names bound in one function, class (`self.x`) or module: name -> (value node, element?, conds)."""

    def __init__(self, parent: _Scope | None = None) -> None:
        self.parent = parent
        self.bound: dict[str, list[tuple[ast.AST, bool]]] = {}

    def bind(self, name: str, node: ast.AST, element: bool = False) -> None:
        self.bound.setdefault(name, []).append((node, element))

    def lookup(self, name: str) -> list[tuple[ast.AST, bool]]:
        s: _Scope | None = self
        while s is not None:
            if name in s.bound:
                return s.bound[name]
            s = s.parent
        return []


def _target_name(node: ast.AST) -> str | None:
    if isinstance(node, ast.Name):
        return node.id
    if isinstance(node, ast.Attribute) and isinstance(node.value, ast.Name) and node.value.id == "self":
        return f"self.{node.attr}"
    return None


def _collect(scope: _Scope, body: list[ast.stmt], only_self: bool = False) -> None:
    """Bind what `body` assigns: `x = ...`, `x: T = ...`, `(x := ...)`, `for x in ...` (an element)."""
    for top in body:
        for node in ast.walk(top):
            pairs: list[tuple[ast.AST, ast.AST, bool]] = []
            if isinstance(node, ast.Assign):
                pairs = [(t, node.value, False) for t in node.targets]
            elif isinstance(node, (ast.AnnAssign, ast.NamedExpr)) and node.value is not None:
                pairs = [(node.target, node.value, False)]
            elif isinstance(node, (ast.For, ast.comprehension)):
                pairs = [(node.target, node.iter, True)]
            for target, value, element in pairs:
                n = _target_name(target)
                if n is not None and (n.startswith("self.") or not only_self):
                    scope.bind(n, value, element)


class _Resolver:
    """Follows an argument of a bus call back to objects of shared.keys (topics, templates, routes)."""

    def __init__(self, tree: ast.Module, keys_mod: types.ModuleType) -> None:
        self.keys = keys_mod
        self.aliases: set[str] = set()  # local names of the shared.keys module
        self.direct: dict[str, str] = {}  # local name -> shared.keys attribute
        for node in ast.walk(tree):
            if isinstance(node, ast.ImportFrom) and node.module == "shared":
                self.aliases |= {a.asname or a.name for a in node.names if a.name == "keys"}
            elif isinstance(node, ast.ImportFrom) and node.module == "shared.keys":
                self.direct |= {a.asname or a.name: a.name for a in node.names}
            elif isinstance(node, ast.Import):
                self.aliases |= {a.asname for a in node.names if a.name == "shared.keys" and a.asname}
        self.module_scope = _Scope()
        _collect(
            self.module_scope, [n for n in tree.body if not isinstance(n, (ast.FunctionDef, ast.ClassDef))]
        )
        self._depth = 0

    def resolve(self, node: ast.AST, scope: _Scope) -> list[tuple[Any, tuple[str, ...]]]:
        """(object, conditions) pairs the expression may evaluate to; [] when it cannot be told."""
        self._depth += 1
        try:
            return [] if self._depth > 20 else self._resolve(node, scope)
        finally:
            self._depth -= 1

    def _resolve(self, node: ast.AST, scope: _Scope) -> list[tuple[Any, tuple[str, ...]]]:
        if isinstance(node, ast.Constant) and isinstance(node.value, str):
            return [(node.value, ())]
        if isinstance(node, ast.Attribute):
            if isinstance(node.value, ast.Name) and node.value.id in self.aliases:
                return [(getattr(self.keys, node.attr), ())] if hasattr(self.keys, node.attr) else []
            if (n := _target_name(node)) is not None and scope.lookup(n):
                return self._bound(n, scope)
            out = []
            for obj, conds in self.resolve(node.value, scope):
                value = getattr(obj, node.attr, None)
                if value is not None and not callable(value):
                    out.append((value, conds))
            return out
        if isinstance(node, ast.Name):
            if node.id in self.direct and hasattr(self.keys, self.direct[node.id]):
                return [(getattr(self.keys, self.direct[node.id]), ())]
            return self._bound(node.id, scope)
        if isinstance(node, ast.Call) and isinstance(node.func, ast.Attribute) and node.args:
            # bus.key(topic), bus.key_of(template): the same key; keys.any_vehicle_key(topic): it for every vehicle
            if node.func.attr in ("key", "key_of", "any_vehicle_key"):
                return self.resolve(node.args[0], scope)
            return []
        if isinstance(node, ast.IfExp):
            test = ast.unparse(node.test)
            return [(o, (test, *c)) for o, c in self.resolve(node.body, scope)] + [
                (o, (f"not ({test})", *c)) for o, c in self.resolve(node.orelse, scope)
            ]
        if isinstance(node, (ast.Tuple, ast.List, ast.Set)):
            items = [o for e in node.elts for o, _ in self.resolve(e, scope)]
            return [(tuple(items), ())] if items else []
        return []

    def _bound(self, name: str, scope: _Scope) -> list[tuple[Any, tuple[str, ...]]]:
        out = []
        for value, element in scope.lookup(name) or self.module_scope.lookup(name):
            for obj, conds in self.resolve(value, scope):
                if element:
                    out += [(o, conds) for o in obj] if isinstance(obj, (tuple, list)) else []
                else:
                    out.append((obj, conds))
        return out


def _conditions(node: ast.AST, parents: dict[ast.AST, ast.AST]) -> tuple[str, ...]:
    """The `if` tests (and conditional expressions) a call sits under, inside its function."""
    conds: list[str] = []
    child, p = node, parents.get(node)
    while p is not None and not isinstance(p, (ast.FunctionDef, ast.AsyncFunctionDef, ast.Lambda)):
        if isinstance(p, (ast.If, ast.IfExp)):
            test = ast.unparse(p.test)
            in_body = child in p.body if isinstance(p.body, list) else child is p.body
            if child is not p.test:
                conds.append(test if in_body else f"not ({test})")
        elif isinstance(p, ast.comprehension) and child is not p.iter:
            conds += [ast.unparse(i) for i in p.ifs]
        child, p = p, parents.get(p)
    return tuple(reversed(conds))


@dataclasses.dataclass
class IoScan:
    inputs: list[Io]
    outputs: list[Io]
    unresolved: list[str]  # "file:line: call" for bus calls whose key could not be told


def _scopes(tree: ast.Module) -> Iterator[tuple[ast.AST, _Scope]]:
    """(function, its scope) for every function; a method's scope sits in its class's `self.x` scope."""

    def walk(node: ast.AST, scope: _Scope) -> Iterator[tuple[ast.AST, _Scope]]:
        for child in ast.iter_child_nodes(node):
            if isinstance(child, ast.ClassDef):
                cls_scope = _Scope(scope)
                for item in ast.walk(child):
                    if isinstance(item, (ast.FunctionDef, ast.AsyncFunctionDef)):
                        _collect(cls_scope, item.body, only_self=True)
                yield from walk(child, cls_scope)
            elif isinstance(child, (ast.FunctionDef, ast.AsyncFunctionDef)):
                fn_scope = _Scope(scope)
                _collect(fn_scope, child.body)
                yield child, fn_scope
                yield from walk(child, fn_scope)
            else:
                yield from walk(child, scope)

    yield tree, _Scope()
    yield from walk(tree, _Scope())


def _function_of(node: ast.AST, parents: dict[ast.AST, ast.AST]) -> ast.AST | None:
    """The innermost function around a node (None at module level)."""
    p = parents.get(node)
    while p is not None and not isinstance(p, (ast.FunctionDef, ast.AsyncFunctionDef)):
        p = parents.get(p)
    return p


def _io_rows(
    obj: Any, conds: tuple[str, ...], method: str, call: ast.Call, code: str, keys_mod: Any
) -> list[Io]:
    Topic, Delivery = keys_mod.Topic, keys_mod.Delivery
    when = " and ".join(f"`{c}`" for c in conds)
    if isinstance(obj, (tuple, list)):
        return [r for o in obj for r in _io_rows(o, conds, method, call, code, keys_mod)]
    if isinstance(obj, Topic):
        if method in ("subscribe_raw", "publish_raw"):
            delivery = "raw bytes (decoded here)" if method == "subscribe_raw" else "raw bytes"
        elif method == "on_message":
            delivery = "every sample (callback)"
        else:
            delivery = obj.delivery.value
            for kw in call.keywords:
                if kw.arg == "delivery" and isinstance(kw.value, ast.Attribute):
                    chosen = getattr(Delivery, kw.value.attr, None)
                    if chosen is not None and chosen is not obj.delivery:
                        delivery = f"{chosen.value} (topic: {obj.delivery.value})"
        name = next((n for n, v in vars(keys_mod).items() if v is obj and n.isupper()), "")
        return [
            Io(obj.template, name, f"`{obj.msg.__name__}`", delivery, obj.doc, _doc_line(obj.msg), when, code)
        ]
    if isinstance(obj, str) and "{v}" in obj:
        name = next((n for n, v in vars(keys_mod).items() if v == obj and n.isupper()), "")
        return [Io(obj, name, "raw bytes (any topic under it)", "raw bytes", "", "", when, code)]
    return []


def scan_io(name: str, root: Path = REPO) -> IoScan:
    """Every bus call in the service's modules, plus what run_service does for it."""
    keys_mod = importlib.import_module("shared.keys")
    inputs: list[Io] = []
    outputs: list[Io] = []
    unresolved: list[str] = []
    uses_runtime = False
    files = [(p, None) for p in _modules(name, root)]
    runtime = root / "shared" / "runtime.py"
    for path, only in files + [(runtime, "run_service")]:
        if only is not None and not uses_runtime:
            continue
        try:
            tree = _parse(path)
        except SyntaxError:
            continue  # a file being written by someone else: --check fails on the next run anyway
        if only is None:
            uses_runtime |= any(
                isinstance(n, ast.Call) and isinstance(n.func, ast.Name) and n.func.id == "run_service"
                for n in ast.walk(tree)
            )
        resolver = _Resolver(tree, keys_mod)
        parents = {c: p for p in ast.walk(tree) for c in ast.iter_child_nodes(p)}
        scopes = dict(_scopes(tree))
        where = path.name if only is None else f"{_rel(path, root)} ({only})"
        for node in ast.walk(tree):
            if not (isinstance(node, ast.Call) and isinstance(node.func, ast.Attribute)):
                continue
            fn = _function_of(node, parents)
            if only is not None and getattr(fn, "name", None) != only:
                continue
            method = node.func.attr
            if method == "declare_token":
                outputs.append(_token(keys_mod, name, node, parents, where))
                continue
            if method not in IN_CALLS and method not in OUT_CALLS or not node.args:
                continue
            scope = scopes[fn if fn is not None else tree]
            conds = _conditions(node, parents)
            rows = [
                r
                for o, c in resolver.resolve(node.args[0], scope)
                for r in _io_rows(o, conds + c, method, node, f"{where}: {method}", keys_mod)
            ]
            if not rows:
                unresolved.append(f"{_rel(path, root)}:{node.lineno}: {ast.unparse(node)[:100]}")
            (inputs if method in IN_CALLS else outputs).extend(rows)
    return IoScan(_merge(inputs), _merge(outputs), unresolved)


def _token(keys_mod: Any, service: str, node: ast.Call, parents: dict[ast.AST, ast.AST], where: str) -> Io:
    arg = node.args[0] if node.args else None
    named = arg.value if isinstance(arg, ast.Constant) and isinstance(arg.value, str) else service
    key = keys_mod.HEALTH_TEMPLATE.replace("{service}", named)
    when = " and ".join(f"`{c}`" for c in _conditions(node, parents))
    meaning = "liveliness token: present while the service runs (`uvla status`, the launcher)"
    return Io(key, "HEALTH_TEMPLATE", "liveliness token", "—", "", meaning, when, f"{where}: declare_token")


def _merge(rows: list[Io]) -> list[Io]:
    """One row per key and delivery: the conditions and call sites of its occurrences joined."""
    merged: dict[tuple[str, str], Io] = {}
    for r in rows:
        k = (r.key, r.delivery)
        m = merged.get(k)
        if m is None:
            merged[k] = r
            continue
        when = (
            ""
            if not (m.when and r.when)
            else m.when
            if r.when in m.when.split(" or ")
            else f"{m.when} or {r.when}"
        )
        code = m.code if r.code in m.code.split("; ") else f"{m.code}; {r.code}"
        merged[k] = dataclasses.replace(m, when=when, code=code)
    return sorted(merged.values(), key=lambda r: (r.key.startswith("@"), r.key, r.delivery))


def _cell(text: str) -> str:
    return " ".join(text.split()).replace("|", "\\|") or "—"


def io_table(rows: list[Io], side: str) -> str:
    if not rows:
        return f"No bus {side} found in the code.\n"
    lines = [
        "| key | message | delivery | route (shared/keys.py) | message meaning | when | code |",
        "| --- | --- | --- | --- | --- | --- | --- |",
    ]
    for r in rows:
        key = f"`{r.key}`" + (f" (`{r.name}`)" if r.name and r.name != "HEALTH_TEMPLATE" else "")
        lines.append(
            f"| {key} | {_cell(r.message)} | {_cell(r.delivery)} | {_cell(r.route)} | {_cell(r.meaning)} "
            f"| {_cell(r.when or 'always')} | {_cell(r.code)} |"
        )
    return "\n".join(lines) + "\n"


# --- config: the fields of the service's config dataclass ---------------------------------------


@dataclasses.dataclass(frozen=True)
class Field:
    key: str
    type: str
    default: str
    unit: str
    meaning: str


def _run_service_call(name: str, root: Path) -> tuple[ast.Call, types.ModuleType] | None:
    for path in _modules(name, root):
        try:
            tree = _parse(path)
        except SyntaxError:
            continue
        for node in ast.walk(tree):
            if (
                isinstance(node, ast.Call)
                and isinstance(node.func, ast.Name)
                and node.func.id == "run_service"
            ):
                return node, importlib.import_module(".".join(path.relative_to(root).with_suffix("").parts))
    return None


def config_class(name: str, root: Path = REPO) -> tuple[type | None, str]:
    """The config dataclass passed to `run_service` in the service's modules, and its module."""
    found = _run_service_call(name, root)
    if found is None or len(found[0].args) < 2:
        return None, ""
    arg, module = found[0].args[1], found[1]
    return (getattr(module, arg.id), module.__name__) if isinstance(arg, ast.Name) else (None, "")


_COMMENT_CACHE: dict[Path, tuple[ast.Module, dict[int, str], list[str]]] = {}
_NOISE = re.compile(r"\s*(fmt: skip|type: ignore\S*|noqa\S*(\s.*)?)\s*$")


def _source(path: Path) -> tuple[ast.Module, dict[int, str], list[str]]:
    if path not in _COMMENT_CACHE:
        text = path.read_text()
        comments: dict[int, str] = {}
        for tok in tokenize.generate_tokens(io.StringIO(text).readline):
            if tok.type == tokenize.COMMENT:
                body = _NOISE.sub("", tok.string.lstrip("#").strip())
                if body:
                    comments[tok.start[0]] = body
        _COMMENT_CACHE[path] = (ast.parse(text, str(path)), comments, text.splitlines())
    return _COMMENT_CACHE[path]


def field_comment(cls: type, field_name: str) -> str:
    """The trailing comment of the field's line(s) in the class that declares it, else the comment
    block right above the field."""
    owner = next((k for k in cls.__mro__ if field_name in vars(k).get("__annotations__", {})), None)
    if owner is None:
        return ""
    try:
        tree, comments, lines = _source(Path(inspect.getsourcefile(owner) or ""))
    except (OSError, TypeError, SyntaxError):
        return ""
    for node in ast.walk(tree):
        if not (isinstance(node, ast.ClassDef) and node.name == owner.__name__):
            continue
        for stmt in node.body:
            if (
                isinstance(stmt, ast.AnnAssign)
                and isinstance(stmt.target, ast.Name)
                and stmt.target.id == field_name
            ):
                end = stmt.end_lineno or stmt.lineno
                trailing = [comments[i] for i in range(stmt.lineno, end + 1) if i in comments]
                if trailing:
                    return " ".join(trailing)
                above: list[str] = []
                i = stmt.lineno - 1
                while i >= 1 and lines[i - 1].strip().startswith("#") and i in comments:
                    above.insert(0, comments[i])
                    i -= 1
                return " ".join(above)
    return ""


def _suffix_unit(parts: list[str]) -> str:
    if len(parts) < 2:
        return ""
    if parts[-1] in CONTEXT_UNITS:
        unit, words = CONTEXT_UNITS[parts[-1]]
        return unit if words & set(parts[:-1]) else ""
    return UNITS.get(parts[-1], "")


def unit_of(field_name: str, comment: str) -> str:
    """The unit a field's name says (`_s`, `_m`, `_hz`, ..., `x_db_per_ntu`: dB/NTU), refined for
    times by the comment ("wall" / "clock time")."""
    name = field_name.lower()
    if name in NAMED_UNITS:
        return NAMED_UNITS[name]
    if "_per_" in name:
        left, right = name.split("_per_", 1)
        num = _suffix_unit(left.split("_"))
        head = right.split("_")[0]
        return f"{num}/{UNITS.get(head, head)}" if num else ""
    parts = name.split("_")
    unit = _suffix_unit(parts)
    if parts[-1] in TIME_UNITS and unit:
        if parts[-2] == "wall" or re.search(r"\bwall\b", comment):
            unit += ", wall clock"
        elif re.search(r"\bclock time\b|\bsim time\b", comment):
            unit += ", service clock"
    return unit


def type_name(tp: Any) -> str:
    origin = typing.get_origin(tp)
    args = typing.get_args(tp)
    if origin is typing.Literal:
        return " \\| ".join(json.dumps(a) for a in args)
    if origin is types.UnionType or origin is typing.Union:
        return " \\| ".join("none" if a is type(None) else type_name(a) for a in args)
    if origin is tuple:
        if len(args) == 2 and args[1] is Ellipsis:
            return f"list of {type_name(args[0])}"
        return "[" + ", ".join(type_name(a) for a in args) + "]"
    if origin in (list, set, frozenset):
        return f"list of {type_name(args[0])}" if args else "list"
    if origin is dict:
        return f"table of {type_name(args[1])}" if args else "table"
    if isinstance(tp, type):
        return tp.__name__
    return str(tp).replace("typing.", "")


def value_text(v: Any) -> str:
    if v is None:
        return "none"
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, str):
        return json.dumps(v)
    if isinstance(v, (tuple, list)):
        return "[" + ", ".join(value_text(x) for x in v) + "]"
    if isinstance(v, dict):
        return "{" + ", ".join(f"{k} = {value_text(x)}" for k, x in v.items()) + "}"
    if dataclasses.is_dataclass(v):
        return type(v).__name__ + "()"
    return repr(v)


def _dataclass_of(tp: Any) -> type | None:
    """The dataclass a field's type names (itself, or inside `X | None`)."""
    if isinstance(tp, type) and dataclasses.is_dataclass(tp):
        return tp
    if typing.get_origin(tp) in (types.UnionType, typing.Union):
        found = [a for a in typing.get_args(tp) if isinstance(a, type) and dataclasses.is_dataclass(a)]
        return found[0] if len(found) == 1 else None
    return None


def _default(f: dataclasses.Field[Any]) -> Any:
    if f.default is not dataclasses.MISSING:
        return f.default
    if f.default_factory is not dataclasses.MISSING:
        return f.default_factory()
    return dataclasses.MISSING


def config_fields(
    cls: type,
    prefix: str = "",
    defaults: Any = None,
    seen: dict[type, str] | None = None,
    skip: frozenset[str] = frozenset(),
) -> list[Field]:
    """Every field, nested dataclasses flattened (`a.b`) with the defaults of their default instance;
    an optional table (`X | None`, unset) met a second time refers to the first one's rows."""
    seen = {} if seen is None else seen
    try:
        hints = typing.get_type_hints(cls)
    except Exception:  # an annotation that does not resolve here: show it as written
        hints = {}
    out: list[Field] = []
    for f in dataclasses.fields(cls):
        if f.name in skip or not f.init:
            continue
        tp = hints.get(f.name, f.type)
        key = prefix + f.name
        value = getattr(defaults, f.name) if defaults is not None else _default(f)
        comment = field_comment(cls, f.name)
        nested = _dataclass_of(tp)
        if nested is None:
            default = "required" if value is dataclasses.MISSING else value_text(value)
            out.append(Field(key, type_name(tp), default, unit_of(f.name, comment), comment))
        elif dataclasses.is_dataclass(value):
            seen.setdefault(nested, key)
            out += config_fields(nested, key + ".", value, seen)
        else:  # unset (none) or required: the table's own defaults apply when it is given
            default = "none" if value is None else "required"
            kind = f"table ({nested.__name__})" + (" \\| none" if value is None else "")
            if nested in seen:
                out.append(
                    Field(
                        key,
                        kind,
                        default,
                        "",
                        "; ".join(x for x in (comment, f"fields as `{seen[nested]}.*`") if x),
                    )
                )
            else:
                seen[nested] = key
                out.append(
                    Field(
                        key,
                        kind,
                        default,
                        "",
                        "; ".join(x for x in (comment, "when set, the fields below") if x),
                    )
                )
                out += config_fields(nested, key + ".", None, seen)
    return out


def _field_table(rows: list[Field]) -> str:
    lines = ["| key | type | default | unit | meaning |", "| --- | --- | --- | --- | --- |"]
    for r in rows:
        lines.append(f"| `{r.key}` | {r.type} | `{r.default}` | {_cell(r.unit)} | {_cell(r.meaning)} |")
    return "\n".join(lines) + "\n"


def _cli_options(name: str, root: Path) -> list[Field]:
    """`add_argument` options of a service that has no config dataclass (the router)."""
    out: list[Field] = []
    for path in _modules(name, root):
        tree = _parse(path)
        module = importlib.import_module(".".join(path.relative_to(root).with_suffix("").parts))
        for node in ast.walk(tree):
            if not (
                isinstance(node, ast.Call)
                and isinstance(node.func, ast.Attribute)
                and node.func.attr == "add_argument"
            ):
                continue
            flags = [a.value for a in node.args if isinstance(a, ast.Constant) and isinstance(a.value, str)]
            kw = {k.arg: k.value for k in node.keywords if k.arg}
            action_node = kw.get("action")
            action = str(action_node.value) if isinstance(action_node, ast.Constant) else ""
            if "default" in kw:
                default = _literal_text(kw["default"], module)
            else:
                default = "false" if action == "store_true" else "none"
            if action == "append":
                default += " (repeatable)"
            out.append(
                Field(
                    ", ".join(flags),
                    "flag" if action.startswith("store_") else "text",
                    default,
                    "",
                    _literal_text(kw["help"], module, quote=False) if "help" in kw else "",
                )
            )
    return out


def _literal_text(node: ast.AST, module: types.ModuleType, quote: bool = True) -> str:
    """A default or help text as the reader sees it: f-strings filled with the module's constants."""
    if isinstance(node, ast.JoinedStr):
        parts = []
        for v in node.values:
            if isinstance(v, ast.Constant):
                parts.append(str(v.value))
            elif isinstance(v, ast.FormattedValue) and isinstance(v.value, ast.Name):
                parts.append(str(getattr(module, v.value.id, "{" + v.value.id + "}")))
            else:
                parts.append("{" + ast.unparse(v) + "}")
        text = "".join(parts)
        return json.dumps(text) if quote else text
    try:
        value = ast.literal_eval(node)
    except ValueError:
        return ast.unparse(node)
    return value_text(value) if quote or not isinstance(value, str) else value


def config_block(name: str, root: Path = REPO) -> str:
    cls, _ = config_class(name, root)
    if cls is None:
        options = _cli_options(name, root)
        if not options:
            return "No configuration: the service takes none.\n"
        lines = [
            f"No config dataclass: `{name}` takes command-line options.\n",
            "| option | kind | default | meaning |",
            "| --- | --- | --- | --- |",
        ]
        lines += [f"| `{o.key}` | {o.type} | `{o.default}` | {_cell(o.meaning)} |" for o in options]
        return "\n".join(lines) + "\n"
    base = importlib.import_module("shared.config").ServiceConfig
    common: frozenset[str] = frozenset()
    if issubclass(cls, base):
        base_defaults = {f.name: _default(f) for f in dataclasses.fields(base)}
        own = {f.name: _default(f) for f in dataclasses.fields(cls)}
        common = frozenset(n for n in base_defaults if own.get(n) == base_defaults[n])
    common_rows = config_fields(base) if common else []
    # The service's own fields refer to a table of the common ones (`bus.*`) rather than repeat it.
    seen = {
        t: k
        for f in dataclasses.fields(base)
        if f.name in common
        for t, k in [(_dataclass_of(typing.get_type_hints(base).get(f.name)), f.name)]
        if t is not None
    }
    text = (
        f"`{cls.__name__}` ({cls.__module__.replace('.', '/')}.py). Set in a TOML file (`[{name}]` table, "
        f"`--config`), the environment (`UVLA_{name.upper()}__FIELD`, `__` between nested tables) or "
        f"`--set key=value` (dotted keys); `--print-config` shows the result.\n\n"
    )
    text += _field_table(config_fields(cls, seen=seen, skip=common))
    if common:
        rows = [r for r in common_rows if r.key.split(".")[0] in common]
        text += (
            f"\n<details><summary>Fields every service has (<code>ServiceConfig</code>, "
            f"shared/config.py)</summary>\n\n{_field_table(rows)}\n</details>\n"
        )
    return text


# --- metrics --------------------------------------------------------------------------------------


@functools.cache
def _imports(path: Path, root: Path) -> frozenset[Path]:
    """Files of the repo's packages that this file imports (parent packages' __init__ included)."""
    try:
        tree = _parse(path)
    except SyntaxError:
        return frozenset()
    pkg = path.relative_to(root).parent.parts
    names: list[str] = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            names += [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            base = ".".join(pkg[: len(pkg) - node.level + 1]) if node.level else ""
            mod = ".".join(x for x in (base, node.module or "") if x)
            names.append(mod)
            names += [f"{mod}.{a.name}" for a in node.names]
    out: set[Path] = set()
    for n in names:
        parts = n.split(".")
        if parts[0] not in ("shared", "services"):
            continue
        for i in range(1, len(parts) + 1):
            for candidate in (
                root.joinpath(*parts[:i]).with_suffix(".py"),
                root.joinpath(*parts[:i], "__init__.py"),
            ):
                if candidate.is_file():
                    out.add(candidate)
    return frozenset(out)


def import_closure(name: str, root: Path = REPO) -> set[Path]:
    todo = list(_modules(name, root))
    seen = set(todo)
    while todo:
        for p in _imports(todo.pop(), root):
            if p not in seen:
                seen.add(p)
                todo.append(p)
    return seen


@functools.cache
def _all_metrics() -> tuple[Any, ...]:
    from tests.deploy.metrics_scan import scan

    return tuple(scan())


def metrics_block(name: str, root: Path = REPO) -> str:
    all_metrics = _all_metrics()
    own_dir = f"services/{name}/"
    closure = {_rel(p, root) for p in import_closure(name, root)}
    own = [m for m in all_metrics if m.source.startswith(own_dir)]
    common = [m for m in all_metrics if m.source == "shared/metrics.py"]
    loaded = [m for m in all_metrics if m.source in closure and m not in own and m not in common]

    def table(ms: list[Any]) -> str:
        lines = ["| metric | type | labels | meaning | defined in |", "| --- | --- | --- | --- | --- |"]
        for m in ms:
            labels = ", ".join(f"`{x}`" for x in m.labels) or "—"
            lines.append(f"| `{m.name}` | {m.kind} | {labels} | {_cell(m.help)} | `{m.source}` |")
        return "\n".join(lines) + "\n"

    text = table(own) if own else "No metrics of its own.\n"
    if loaded:
        text += "\nFrom the modules it imports:\n\n" + table(loaded)
    text += (
        "\nEvery service process also has "
        + ", ".join(f"`{m.name}`" for m in common)
        + " (shared/metrics.py; all in docs/metrics.md), on `metrics_port` (`/metrics`; -1: none).\n"
    )
    return text


# --- lifecycle: what run_service does with the service on start, signals and errors ----------------


def lifecycle_block(name: str, root: Path = REPO) -> str:
    found = _run_service_call(name, root)
    if found is None:
        return (
            f"`{name}` does not use `run_service`: its own `main()` handles signals and exit codes (above).\n"
        )
    call, module = found
    factory = (
        getattr(module, call.args[2].id, None)
        if len(call.args) > 2 and isinstance(call.args[2], ast.Name)
        else None
    )
    serve = any(k.arg == "serve" for k in call.keywords)
    closes = callable(getattr(factory, "close", None))
    lines = [
        "Process lifecycle (shared/runtime.py `run_service`):",
        "",
        "- a configuration error (an unknown key, an ill-typed value, a failed check) names the key and exits 2:"
        " the config's own checks before anything starts, the service's (a file it cannot load) once connected;",
    ]
    if serve:
        lines.append("- its HTTP side starts before the bus, so it serves while the router is unreachable;")
    lines += [
        "- no router reachable: it logs `waiting for the router` (again every 30 s) and waits"
        " (`bus.connect_timeout_ms = -1`; with a timeout it exits 1, `bus unavailable`);"
        " a signal still stops it at once;",
        "- SIGINT / SIGTERM: a clean stop, exit 0"
        + (", after its `close()`" if closes else "")
        + ", the Zenoh session closed; a third signal exits 1 at once; with `watch_parent` it also stops when"
        " its launcher dies;",
        "- an unhandled error is logged (`service failed`) and exits 1; its liveliness token goes with the"
        " session, and the launcher (`uvla up`) restarts a service that exited, with backoff;",
        "- a message that does not decode as its topic's type is dropped, counted in"
        " `uvla_messages_rejected_total{key,reason}` and logged once per key and reason.",
    ]
    return "\n".join(lines) + "\n"


_KEY_WORD = re.compile(r"`([a-z0-9_{}*]+(?:/[a-z0-9_{}*]+)+)`")


def _key_suffixes() -> set[str]:
    """Every key and wildcard of shared/keys.py, also without its `uvla/{v}/` or `uvla/` head."""
    keys_mod = importlib.import_module("shared.keys")
    templates = [t.template for t in keys_mod.ALL_TOPICS]
    templates += [v for n, v in vars(keys_mod).items() if n.endswith("WILDCARD") and isinstance(v, str)]
    out = set()
    for t in templates:
        out |= {t, t.removeprefix("uvla/"), t.removeprefix("uvla/{v}/")}
    return out


def _matches(word: str, known: set[str]) -> bool:
    if word in known:
        return True
    if "*" not in word:
        return False
    pattern = re.compile(re.escape(word).replace(r"\*\*", ".*").replace(r"\*", "[^/]+") + "$")
    return any(pattern.match(k) for k in known)


def stale_keys(text: str) -> list[str]:
    """Keys named in the prose (backticked, e.g. `nav/state`, `uvla/{v}/uplink/**`) that match no
    key of shared/keys.py; a word whose first chunk is no key's (a file path, a ROS frame) is not a key."""
    prose = BLOCK_RE.sub("", text)
    known = _key_suffixes()
    heads = {k.split("/")[0] for k in known} - {"{v}"}
    return sorted(
        {w for w in _KEY_WORD.findall(prose) if w.split("/")[0] in heads and not _matches(w, known)}
    )


# --- the README -------------------------------------------------------------------------------------


def blocks(name: str, root: Path = REPO) -> tuple[dict[str, str], list[str], list[str]]:
    """The generated blocks of one service, the bus calls whose key could not be told, and the
    blocks that could not be made (a module that does not import: a dependency missing here)."""
    io_scan = scan_io(name, root)
    out = {"inputs": io_table(io_scan.inputs, "inputs"), "outputs": io_table(io_scan.outputs, "outputs")}
    errors = []
    for block, make in (("config", config_block), ("metrics", metrics_block), ("lifecycle", lifecycle_block)):
        try:
            out[block] = make(name, root)
        except Exception as e:  # the others are still made; this one is left as it is and reported
            errors.append(f"services/{name}: the '{block}' block cannot be made: {type(e).__name__}: {e}")
    return out, io_scan.unresolved, errors


def _wrap(block: str, body: str) -> str:
    return f"<!-- generated:{block} -->\n{body}<!-- /generated -->"


def skeleton(name: str, generated: dict[str, str]) -> str:
    parts = [f"# {name} — {PLACEHOLDER}\n"]
    for section in SECTIONS:
        body = [PLACEHOLDER] if section in ("What it is", "Failure behaviour") else []
        body += [_wrap(b, generated.get(b, PLACEHOLDER + "\n")) for b, s in BLOCKS.items() if s == section]
        parts.append(f"## {section}\n\n" + "\n\n".join(body) + "\n")
    return "\n".join(parts)


def update(text: str, generated: dict[str, str]) -> str:
    """The README with its generated blocks rewritten; a missing block goes under its heading (or
    into a new section at the end)."""
    found = {m.group("name") for m in BLOCK_RE.finditer(text)}
    text = BLOCK_RE.sub(
        lambda m: _wrap(m.group("name"), generated.get(m.group("name"), m.group("body"))), text
    )
    for block, section in BLOCKS.items():
        if block in found or block not in generated:
            continue
        heading = re.search(rf"^## {re.escape(section)}[ \t]*\n", text, re.M)
        if heading:
            text = (
                text[: heading.end()] + "\n" + _wrap(block, generated[block]) + "\n" + text[heading.end() :]
            )
        else:
            text = text.rstrip("\n") + f"\n\n## {section}\n\n" + _wrap(block, generated[block]) + "\n"
    return text


def sections(text: str) -> list[str]:
    return re.findall(r"^## (.+?)\s*$", text, re.M)


def problems(name: str, root: Path = REPO, generated: dict[str, str] | None = None) -> list[str]:
    """What is wrong with one service's README (nothing: it is in shape and agrees with the code)."""
    path = readme_path(name, root)
    rel = _rel(path, root)
    if not path.is_file():
        return [f"{rel}: missing (python -m tools.service_readme --write makes a skeleton)"]
    text = path.read_text()
    out = []
    have = sections(text)
    out += [f"{rel}: no '## {s}' section" for s in SECTIONS if s not in have]
    if PLACEHOLDER in text:
        out.append(f"{rel}: still has '{PLACEHOLDER}' prose")
    out += [f"{rel}: names the key `{k}`, which shared/keys.py does not have" for k in stale_keys(text)]
    if generated is None:
        generated, _, errors = blocks(name, root)
        out += errors
    present = {m.group("name"): m.group("body") for m in BLOCK_RE.finditer(text)}
    for block, body in generated.items():
        if block not in present:
            out.append(f"{rel}: no generated '{block}' block")
        elif present[block] != body:
            diff = difflib.unified_diff(
                present[block].splitlines(), body.splitlines(), "README", "code", lineterm="", n=0
            )
            shown = "\n".join(f"    {line}" for line in list(diff)[2:14])
            out.append(f"{rel}: the '{block}' block differs from the code (run --write):\n{shown}")
    return out


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m tools.service_readme", description=__doc__.split("\n\n")[0])
    mode = p.add_mutually_exclusive_group(required=True)
    mode.add_argument(
        "--write", action="store_true", help="rewrite the generated blocks (skeletons for new services)"
    )
    mode.add_argument(
        "--check", action="store_true", help="exit 1 if any README is missing, misshapen or stale"
    )
    p.add_argument("services", nargs="*", help="only these services (default: all)")
    args = p.parse_args(argv)
    names = args.services or service_names()
    unknown = sorted(set(names) - set(service_names()))
    if unknown:
        p.error(f"not services: {', '.join(unknown)}")
    failed: list[str] = []
    not_made: list[str] = []
    for name in names:
        generated, unresolved, errors = blocks(name)
        not_made += errors
        path = readme_path(name)
        if args.write:
            old = path.read_text() if path.is_file() else None
            new = skeleton(name, generated) if old is None else update(old, generated)
            if new != old:
                path.write_text(new)
                print(f"wrote {_rel(path, REPO)}")
            for u in unresolved:
                print(f"note: key not told from the code (not listed): {u}", file=sys.stderr)
        failed += problems(name, generated=generated)
    for f in not_made + failed:
        print(f, file=sys.stderr)
    if args.check and not (failed or not_made):
        print(f"{len(names)} service README{'s agree' if len(names) != 1 else ' agrees'} with the code")
    return 1 if not_made or (failed and args.check) else 0


if __name__ == "__main__":
    raise SystemExit(main())
