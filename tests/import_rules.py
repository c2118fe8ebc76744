"""The architecture as rules on imports, read from the source with ``ast`` (nothing is imported).

Every ``import``/``from ... import`` counts, wherever it sits: at the top, inside a function (a lazy
import is still an arrow) or under ``TYPE_CHECKING`` (a type-only arrow still ties the two modules).
``from pkg import name`` counts as an import of ``pkg.name`` when that is a module of the tree.

Three checks: ``violations`` (an arrow against the layers of DESIGN.md), ``cycles`` (strongly
connected groups of modules in the whole import graph) and ``truth_readers`` (a module of the
daemon that names the simulator's ground truth, which nothing in the daemon may read).
"""

from __future__ import annotations

import ast
from collections.abc import Iterable, Iterator
from dataclasses import dataclass
from pathlib import Path

PACKAGES = ("idrive", "hal", "drivers", "sim_backends")

# (importer prefix, forbidden prefixes, why). A module matches the most specific rule first; all
# matching rules apply. The floors of idrive, top down: cli; bench and fleet; daemon and review;
# field (the farm's files: under review and the fleet, over recording's geodesy); recording; control; config;
# the shared ground (bus, errors, vtime, logsetup, console, wire).
WINGS = ("idrive.cli", "idrive.bench", "idrive.fleet", "idrive.daemon", "idrive.review", "idrive.field",
         "idrive.recording", "idrive.control", "idrive.config")
SHARED_GROUND = ("idrive.bus", "idrive.errors", "idrive.vtime", "idrive.logsetup", "idrive.console", "idrive.wire")
RULES: tuple[tuple[str, tuple[str, ...], str], ...] = (
    ("hal", ("idrive", "drivers", "sim_backends"), "hal is the contract: it imports no backend and no daemon"),
    ("drivers", ("idrive", "sim_backends"), "a driver knows its device and the HAL only"),
    ("sim_backends", ("idrive",), "the simulator never imports the daemon"),
    ("idrive.control", ("idrive.daemon", "idrive.recording", "idrive.review", "idrive.bench", "idrive.cli",
                        "idrive.fleet"),
     "the robot's core knows no socket, file format, review tool or benchmark"),
    ("idrive.recording", ("idrive.daemon", "idrive.review", "idrive.bench", "idrive.cli", "idrive.fleet"),
     "recording sits under the daemon and review"),
    ("idrive.review", ("idrive.daemon", "idrive.bench", "idrive.cli", "idrive.fleet"),
     "review tools run without the daemon"),
    ("idrive.field", ("idrive.daemon", "idrive.review", "idrive.bench", "idrive.cli", "idrive.fleet"),
     "a farm's files are read and written without the daemon or a recording: review and the fleet use it, "
     "it uses neither (of the recording wing it takes the geodesy only, idrive.recording.geo)"),
    ("idrive.daemon", ("idrive.review", "idrive.bench", "idrive.cli", "idrive.fleet"),
     "the daemon on the tablet needs no review tool, benchmark or fleet service (its MQTT client is its own)"),
    ("idrive.fleet", ("idrive.review", "idrive.bench", "idrive.cli", "idrive.recording", "idrive.daemon"),
     "the fleet talks to daemons over MQTT and JSON-RPC; only its simulation starts them (as processes)"),
    ("idrive.bench", ("idrive.cli",), "the entry point sits on top"),
    ("idrive.config", tuple(w for w in WINGS if w != "idrive.config"),
     "the configuration sits under every wing that reads it"),
    *((g, WINGS, "the shared ground imports no wing") for g in SHARED_GROUND),
)
# Arrows a rule above forbids that the design allows, each with its reason.
EXCEPTIONS: tuple[tuple[str, str, str], ...] = (
    ("idrive.fleet.simrobot", "idrive.daemon", "the fleet simulation's robot process runs a daemon in it"),
)
# Only these may import the simulator (tests may too; they are not in the tree checked).
SIM_IMPORTERS = ("idrive.bench", "idrive.cli", "sim_backends")


@dataclass(frozen=True)
class Arrow:
    importer: str
    imported: str
    path: Path
    line: int


@dataclass(frozen=True)
class Violation:
    arrow: Arrow
    why: str

    def __str__(self) -> str:
        a = self.arrow
        return f"{a.path}:{a.line}: {a.importer} imports {a.imported}: {self.why}"


def _within(name: str, prefix: str) -> bool:
    return name == prefix or name.startswith(prefix + ".")


def module_name(root: Path, path: Path) -> str:
    parts = list(path.relative_to(root).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


def modules(root: Path, packages: Iterable[str] = PACKAGES) -> dict[str, Path]:
    found: dict[str, Path] = {}
    for pkg in packages:
        for path in sorted((root / pkg).rglob("*.py")):
            found[module_name(root, path)] = path
    return found


def arrows(root: Path, packages: Iterable[str] = PACKAGES) -> Iterator[Arrow]:
    mods = modules(root, packages)
    for name, path in mods.items():
        is_pkg = path.name == "__init__.py"
        tree = ast.parse(path.read_text(encoding="utf-8"), str(path))
        for node in ast.walk(tree):
            if isinstance(node, ast.Import):
                for alias in node.names:
                    yield Arrow(name, alias.name, path, node.lineno)
            elif isinstance(node, ast.ImportFrom):
                if node.level:  # relative: resolve against this module's package
                    base = name.split(".") if is_pkg else name.split(".")[:-1]
                    base = base[: len(base) - (node.level - 1)]
                    target = ".".join([*base, *([node.module] if node.module else [])])
                else:
                    target = node.module or ""
                for alias in node.names:
                    sub = f"{target}.{alias.name}"
                    yield Arrow(name, sub if sub in mods else target, path, node.lineno)


def violations(root: Path, packages: Iterable[str] = PACKAGES) -> list[Violation]:
    out: list[Violation] = []
    for a in arrows(root, packages):
        if a.imported.split(".")[0] not in PACKAGES:
            continue
        for importer, forbidden, why in RULES:
            allowed = any(_within(a.importer, i) and _within(a.imported, t) for i, t, _ in EXCEPTIONS)
            if _within(a.importer, importer) and any(_within(a.imported, f) for f in forbidden) and not allowed:
                out.append(Violation(a, why))
        if _within(a.imported, "sim_backends") and not any(_within(a.importer, p) for p in SIM_IMPORTERS):
            out.append(Violation(a, "only idrive.bench and idrive.cli import sim_backends"))
    return out


def cycles(root: Path, packages: Iterable[str] = PACKAGES) -> list[list[str]]:
    """Groups of modules that import each other, directly or round a loop (Tarjan's SCC).

    A package's ``__init__`` is left out as a target: importing ``idrive.control.fsm`` runs
    ``idrive/control/__init__.py`` first, but that is Python's order, not a design arrow.
    """
    mods = modules(root, packages)
    graph: dict[str, set[str]] = {m: set() for m in mods}
    for a in arrows(root, packages):
        if a.imported in mods and a.imported != a.importer and mods[a.imported].name != "__init__.py":
            graph[a.importer].add(a.imported)
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    found: list[list[str]] = []
    counter = 0

    def visit(v: str) -> None:
        nonlocal counter
        index[v] = low[v] = counter
        counter += 1
        stack.append(v)
        on_stack.add(v)
        for w in sorted(graph[v]):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on_stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            group = []
            while True:
                w = stack.pop()
                on_stack.discard(w)
                group.append(w)
                if w == v:
                    break
            if len(group) > 1:
                found.append(sorted(group))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return found


# The simulator's ground truth (hal.messages.SimTruth on /sim/truth) is for review and benchmarks:
# only these may name it; the daemon gets by on its sensors, as on the field.
TRUTH_NAMES = ("SimTruth", "TOPIC_SIM_TRUTH")
TRUTH_TOPIC = "/sim/truth"
TRUTH_ALLOWED = ("hal", "sim_backends", "idrive.bench", "idrive.review", "idrive.cli")


def _docstrings(tree: ast.AST) -> set[int]:
    out = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Module | ast.ClassDef | ast.FunctionDef | ast.AsyncFunctionDef):
            body = node.body
            if body and isinstance(body[0], ast.Expr) and isinstance(body[0].value, ast.Constant):
                out.add(id(body[0].value))
    return out


def truth_readers(root: Path, packages: Iterable[str] = PACKAGES) -> list[str]:
    """Every place outside the allowed wings that names the truth: its type, its topic constant, or
    the topic as a string (docstrings may speak of it; code may not)."""
    out: list[str] = []
    for name, path in modules(root, packages).items():
        if any(_within(name, p) for p in TRUTH_ALLOWED):
            continue
        tree = ast.parse(path.read_text(encoding="utf-8"), str(path))
        docs = _docstrings(tree)
        for node in ast.walk(tree):
            hit = ""
            if isinstance(node, ast.Name) and node.id in TRUTH_NAMES:
                hit = node.id
            elif isinstance(node, ast.Attribute) and node.attr in TRUTH_NAMES:
                hit = node.attr
            elif isinstance(node, ast.alias) and node.name.split(".")[-1] in TRUTH_NAMES:
                hit = node.name
            elif (isinstance(node, ast.Constant) and isinstance(node.value, str) and TRUTH_TOPIC in node.value
                  and id(node) not in docs):
                hit = repr(node.value)
            if hit:
                line = getattr(node, "lineno", 0)
                out.append(f"{path}:{line}: {name} names the simulator's truth ({hit}): nothing in the daemon "
                           "may read it")
    return out
