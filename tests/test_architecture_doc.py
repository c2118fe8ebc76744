"""ARCHITECTURE.md names only what exists, and stays one page.

The page is the newcomer's map; a map that names a module that moved sends them to the wrong room.
So every path it writes in backquotes (and every tree path in its diagram) must exist, and every
dotted name that starts with one of the packages must resolve: the longest prefix that is a module
(a file or a package of the tree), then each further part a name defined at the top of that module,
then a member of that class, read with ``ast`` (nothing is imported, so a wing with heavy imports
costs nothing here). A ``Class.member`` written without its module cannot be checked and is refused.
"""

from __future__ import annotations

import ast
import re
from pathlib import Path

from tests.conftest import ROOT

DOC = ROOT / "ARCHITECTURE.md"
MAX_LINES = 300
PACKAGES = ("idrive", "hal", "drivers", "sim_backends")
TREE_DIRS = (*PACKAGES, "configs", "systemd", "tests", "tools", "docs", "examples")
FILE_SUFFIXES = frozenset({"md", "py", "toml", "js", "html", "css", "json", "txt", "bin", "log", "service",
                           "rules", "network", "sysusers"})

_FENCE = re.compile(r"^```.*?^```[^\n]*$", re.S | re.M)
_SPAN = re.compile(r"`([^`\n]+)`")
_PATH = re.compile(r"[\w.-]+(?:/[\w.-]+)*/?")
_DOTTED = re.compile(r"[A-Za-z_]\w*(?:\.[A-Za-z_]\w*)+")
_TREE_PATH = re.compile(rf"(?<![\w./-])(?:{'|'.join(TREE_DIRS)})/[\w./-]*")


def references(text: str) -> tuple[list[str], list[str], list[str]]:
    """The page's paths, its package-dotted names, and the ``Class.member`` spans that lack a module."""
    paths: list[str] = []
    dotted: list[str] = []
    bare: list[str] = []
    for block in _FENCE.findall(text):
        paths += _TREE_PATH.findall(block)
    for span in _SPAN.findall(_FENCE.sub("", text)):
        if " " in span or span.startswith("/"):
            continue  # a command line, a bus topic: not a name of the tree
        if "/" in span:
            if _PATH.fullmatch(span):
                paths.append(span)
            continue
        if not _DOTTED.fullmatch(span):
            continue
        parts = span.split(".")
        if parts[0] in PACKAGES:
            dotted.append(span)
        elif len(parts) == 2 and parts[1] in FILE_SUFFIXES:
            paths.append(span)  # a file at the root: README.md
        elif parts[0][:1].isupper():
            bare.append(span)
        # else a config key or an RPC method (estimator.publish_hz, estop.reset)
    return paths, dotted, bare


def _module_file(root: Path, parts: list[str]) -> Path | None:
    base = root.joinpath(*parts)
    for candidate in (base.with_name(base.name + ".py"), base / "__init__.py"):
        if candidate.is_file():
            return candidate
    return None


def _top_level(body: list[ast.stmt]) -> dict[str, ast.stmt]:
    """Names bound at the top of a module or a class body (inside top-level ``if``/``try`` too)."""
    out: dict[str, ast.stmt] = {}
    for node in body:
        if isinstance(node, ast.ClassDef | ast.FunctionDef | ast.AsyncFunctionDef):
            out[node.name] = node
        elif isinstance(node, ast.Assign):
            for target in node.targets:
                for name in ast.walk(target):
                    if isinstance(name, ast.Name):
                        out[name.id] = node
        elif isinstance(node, ast.AnnAssign) and isinstance(node.target, ast.Name):
            out[node.target.id] = node
        elif isinstance(node, ast.ImportFrom | ast.Import):
            for alias in node.names:
                out[(alias.asname or alias.name).split(".")[0]] = node
        elif isinstance(node, ast.If):
            out.update(_top_level(node.body))
            out.update(_top_level(node.orelse))
        elif isinstance(node, ast.Try):
            out.update(_top_level(node.body))
    return out


def resolve(root: Path, name: str) -> str:
    """"" when ``name`` exists in the tree under ``root``; else why it does not."""
    parts = name.split(".")
    for i in range(len(parts), 0, -1):
        path = _module_file(root, parts[:i])
        if path is not None:
            break
    else:
        return f"`{name}`: no module {parts[0]} in the tree"
    module, rest = ".".join(parts[:i]), parts[i:]
    body = ast.parse(path.read_text(encoding="utf-8"), str(path)).body
    where = module
    for depth, part in enumerate(rest):
        found = _top_level(body).get(part)
        if found is None:
            return f"`{name}`: {where} defines no {part} ({path.relative_to(root)})"
        if depth + 1 < len(rest):
            if not isinstance(found, ast.ClassDef):
                kind = "an import" if isinstance(found, ast.ImportFrom | ast.Import) else "not a class"
                return f"`{name}`: {where}.{part} is {kind}: name it where it is defined"
            body = found.body
        where = f"{where}.{part}"
    return ""


def problems(doc: Path, root: Path = ROOT) -> list[str]:
    text = doc.read_text(encoding="utf-8")
    out: list[str] = []
    lines = len(text.splitlines())
    if lines >= MAX_LINES:
        out.append(f"{doc.name} has {lines} lines: it must stay under {MAX_LINES}")
    paths, dotted, bare = references(text)
    for p in paths:
        target = root / p.rstrip("/")
        if not target.exists():
            out.append(f"`{p}`: no such file or folder")
        elif p.endswith("/") and not target.is_dir():
            out.append(f"`{p}`: written as a folder, but it is a file")
    for name in dotted:
        why = resolve(root, name)
        if why:
            out.append(why)
    out += [f"`{b}`: name it with its module (package.module.{b})" for b in bare]
    return out


def test_every_name_on_the_page_exists() -> None:
    assert problems(DOC) == []
    paths, dotted, _ = references(DOC.read_text(encoding="utf-8"))
    # the page is a map: it must name the rooms and the types, or there is nothing to check
    assert len(set(paths)) >= 30 and len(set(dotted)) >= 60, (len(set(paths)), len(set(dotted)))
    assert {"idrive/cli.py", "hal/", "drivers/", "sim_backends/", "idrive/wire/"} <= set(paths)
    assert {"idrive.daemon.port.ControlPort.call", "idrive.control.supervisor.Supervisor.dispatch",
            "idrive.recording.recorder.Recorder"} <= set(dotted)


def test_a_wrong_name_on_the_page_is_caught(tmp_path: Path) -> None:
    planted = {
        "`idrive/daemon/portal.py`": "`idrive/daemon/portal.py`: no such file or folder",
        "`idrive/daemon/port.py/`": "`idrive/daemon/port.py/`: written as a folder, but it is a file",
        "`idrive.daemon.port.ControlGate`": "`idrive.daemon.port.ControlGate`: idrive.daemon.port defines no "
                                            "ControlGate (idrive/daemon/port.py)",
        "`idrive.daemon.port.ControlPort.cal`": "`idrive.daemon.port.ControlPort.cal`: idrive.daemon.port.ControlPort "
                                                "defines no cal (idrive/daemon/port.py)",
        "`idrive.daemon.port.DRAIN_BATCH.x`": "`idrive.daemon.port.DRAIN_BATCH.x`: idrive.daemon.port.DRAIN_BATCH is "
                                              "not a class: name it where it is defined",
        "`idrive.config.InputError.report`": "`idrive.config.InputError.report`: idrive.config.InputError is an "
                                             "import: name it where it is defined",
        "`nowhere.at.all`": "",  # not a package of the tree: a config key, left alone
        "`idrive_x.y`": "",
        "`ControlPort.call`": "`ControlPort.call`: name it with its module (package.module.ControlPort.call)",
    }
    # the page's first half (the diagram and the code map's first rooms) as the ground the names are planted in
    text = "".join(DOC.read_text(encoding="utf-8").splitlines(keepends=True)[:120])
    baseline = _write(tmp_path / "base", text)
    before = problems(baseline)
    fence = "```\n idrive/nowhere/   a room that was never built\n```\n"
    copy = _write(tmp_path / "planted", text + "\n" + fence + "".join(f"- {span}\n" for span in planted))
    expected = [w for w in planted.values() if w] + ["`idrive/nowhere/`: no such file or folder"]
    assert sorted(problems(copy)) == sorted(before + expected)

    long = _write(tmp_path / "long", text + "\n" * (MAX_LINES - len(text.splitlines())))
    assert problems(long) == [f"ARCHITECTURE.md has {MAX_LINES} lines: it must stay under {MAX_LINES}", *before]


def _write(folder: Path, text: str) -> Path:
    folder.mkdir()
    path = folder / "ARCHITECTURE.md"
    path.write_text(text, encoding="utf-8")
    return path


def test_a_dotted_name_resolves_through_packages_and_class_bodies(tmp_path: Path) -> None:
    pkg = tmp_path / "idrive" / "deep"
    pkg.mkdir(parents=True)
    (tmp_path / "idrive" / "__init__.py").write_text("")
    (pkg / "__init__.py").write_text("from idrive.deep.mod import Thing\nVERSION: str = '1'\n")
    (pkg / "mod.py").write_text("class Thing:\n    LIMIT = 3\n    class Inner:\n        def go(self) -> None: ...\n"
                                "\n    async def run(self) -> None: ...\n\nif True:\n    def late() -> None: ...\n")
    for good in ("idrive", "idrive.deep", "idrive.deep.VERSION", "idrive.deep.Thing", "idrive.deep.mod.Thing.run",
                 "idrive.deep.mod.Thing.LIMIT", "idrive.deep.mod.Thing.Inner.go", "idrive.deep.mod.late"):
        assert resolve(tmp_path, good) == "", good
    assert resolve(tmp_path, "idrive.deep.mod.Thing.Inner.stop") == (
        "`idrive.deep.mod.Thing.Inner.stop`: idrive.deep.mod.Thing.Inner defines no stop (idrive/deep/mod.py)")
    assert resolve(tmp_path, "idrive.deep.other.Thing") == (
        "`idrive.deep.other.Thing`: idrive.deep defines no other (idrive/deep/__init__.py)")
    assert resolve(tmp_path, "hal.clock") == "`hal.clock`: no module hal in the tree"
