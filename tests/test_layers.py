"""The shape of the house holds: no arrow against the layers, no import circle (tests/import_rules.py)."""

from __future__ import annotations

from pathlib import Path

import pytest

from tests.import_rules import arrows, cycles, truth_readers, violations

ROOT = Path(__file__).resolve().parent.parent


def test_the_tree_keeps_its_layers() -> None:
    found = [str(v) for v in violations(ROOT)]
    assert found == []


def test_no_module_imports_itself_round_a_loop() -> None:
    assert cycles(ROOT) == []


def test_nothing_in_the_daemon_reads_the_simulators_truth() -> None:
    assert truth_readers(ROOT) == []


@pytest.mark.parametrize(("module", "text"), [
    ("idrive/control/peek.py", "def f(bus):\n    bus.listen(print, ['/sim/truth'])\n"),
    ("idrive/daemon/peek.py", "from hal.messages import SimTruth\n"),
    ("idrive/recording/peek.py", "import hal.messages\nT = hal.messages.TOPIC_SIM_TRUTH\n"),
])
def test_a_daemon_module_that_names_the_truth_is_caught(tmp_path: Path, module: str, text: str) -> None:
    root = _tree(tmp_path, {module: text, "idrive/bench/ok.py": "from hal.messages import SimTruth\n",
                            "idrive/control/doc.py": '"""It never reads /sim/truth."""\n'})
    found = truth_readers(root)
    assert len(found) == 1 and found[0].startswith(f"{root / module}:") and "simulator's truth" in found[0]


def test_the_checker_reads_lazy_and_type_only_imports() -> None:
    seen = {(a.importer, a.imported) for a in arrows(ROOT)}
    # lazy, inside a function: the CLI dispatches to the bench wing
    assert ("idrive.cli", "idrive.bench.simulate") in seen
    # the protocol module is imported by the server; the server by the daemon
    assert ("idrive.daemon.service", "idrive.daemon.server") in seen
    assert len(seen) > 300


def _tree(tmp_path: Path, files: dict[str, str]) -> Path:
    for rel, text in files.items():
        p = tmp_path / rel
        p.parent.mkdir(parents=True, exist_ok=True)
        p.write_text(text)
    for pkg in ("idrive", "hal", "drivers", "sim_backends"):
        (tmp_path / pkg).mkdir(exist_ok=True)
        (tmp_path / pkg / "__init__.py").touch()
    return tmp_path


@pytest.mark.parametrize(("module", "line", "why"), [
    ("idrive/control/bad.py", "from idrive.daemon.server import RpcServer\n", "the robot's core"),
    ("idrive/control/bad.py", "def f():\n    from idrive.recording import recorder\n", "the robot's core"),
    ("idrive/control/bad.py", "from typing import TYPE_CHECKING\nif TYPE_CHECKING:\n    import idrive.bench.soak\n",
     "the robot's core"),
    ("idrive/recording/bad.py", "from idrive.review.logs import info\n", "recording sits under"),
    ("idrive/daemon/bad.py", "import sim_backends.world\n", "only idrive.bench and idrive.cli"),
    ("idrive/review/bad.py", "from sim_backends import world\n", "only idrive.bench and idrive.cli"),
    ("hal/bad.py", "from drivers.roboteq import backend\n", "hal is the contract"),
    ("drivers/x/bad.py", "from sim_backends.world import World\n", "a driver knows"),
    ("sim_backends/bad.py", "from idrive.config import load_config\n", "never imports the daemon"),
    ("idrive/config/__init__.py", "from idrive.daemon import server\n", "the configuration sits under"),
    ("idrive/config/fleet.py", "def f():\n    import idrive.daemon.server\n", "the configuration sits under"),
    ("idrive/daemon/bad.py", "from idrive.fleet.coordinator import Coordinator\n", "the daemon on the tablet"),
    ("idrive/daemon/bad.py", "from idrive.fleet import plan\n", "the daemon on the tablet"),
    ("idrive/fleet/coordinator.py", "from idrive.daemon.surface import Session\n", "only its simulation"),
    ("idrive/console/args.py", "from idrive.config import load_config\n", "the shared ground"),
    ("idrive/wire/jsonrpc.py", "from idrive.daemon import server\n", "the shared ground"),
    ("idrive/bench/bad.py", "from idrive.cli import main\n", "the entry point sits on top"),
])
def test_a_forbidden_import_is_caught_with_its_place(tmp_path: Path, module: str, line: str, why: str) -> None:
    root = _tree(tmp_path, {
        module: line,
        "idrive/control/__init__.py": "", "idrive/daemon/__init__.py": "", "idrive/daemon/server.py": "",
        "idrive/recording/__init__.py": "", "idrive/recording/recorder.py": "", "idrive/review/__init__.py": "",
        "idrive/review/logs.py": "", "idrive/bench/__init__.py": "", "idrive/bench/soak.py": "",
        "drivers/roboteq/__init__.py": "", "drivers/roboteq/backend.py": "", "sim_backends/world.py": "",
        "idrive/fleet/__init__.py": "", "idrive/fleet/coordinator.py": "", "idrive/fleet/plan.py": "",
        "idrive/daemon/surface.py": "", "idrive/config/__init__.py": "", "idrive/cli.py": "",
        **{module: line},
    })
    found = violations(root)
    texts = [str(v) for v in found]
    assert any(why in t for t in texts), texts
    for text in texts:  # each names the file and the import's own line
        assert text.startswith(f"{root / module}:{line.count(chr(10))}: "), text


def test_allowed_arrows_pass(tmp_path: Path) -> None:
    root = _tree(tmp_path, {
        "idrive/bench/sim.py": "import sim_backends.world\nfrom idrive.daemon import server\n",
        "idrive/cli.py": "def main():\n    from sim_backends import world\n",
        "idrive/daemon/server.py": "from idrive.control import fsm\nfrom idrive.recording import recorder\n",
        "idrive/control/fsm.py": "from idrive import config\nfrom hal import messages\n",
        "idrive/recording/recorder.py": "", "idrive/config/__init__.py": "", "hal/messages.py": "",
        "sim_backends/world.py": "from drivers.la25 import j1939\n",
        "drivers/la25/j1939.py": "from hal import messages\n",
        "idrive/fleet/simrobot.py": "def main():\n    from idrive.daemon import server\n",
        "idrive/fleet/coordinator.py": "from idrive.wire import fleet\nfrom idrive.config import fleet as cf\n",
        "idrive/daemon/mqtt.py": "from idrive.wire.fleet import Topics\nfrom idrive.console import args\n",
        "idrive/wire/__init__.py": "", "idrive/wire/fleet.py": "from idrive.errors import InputError\n",
        "idrive/config/fleet.py": "", "idrive/console/args.py": "", "idrive/errors.py": "",
    })
    assert violations(root) == []
    assert cycles(root) == []


def test_a_circle_is_found_through_a_third_module_and_relative_imports(tmp_path: Path) -> None:
    root = _tree(tmp_path, {
        "idrive/recording/__init__.py": "",
        "idrive/recording/recorder.py": "from idrive.recording import writer\n",
        "idrive/recording/writer.py": "from . import codec\n",
        "idrive/recording/codec.py": "def f():\n    from idrive.recording.recorder import Recorder\n",
        "idrive/recording/tap.py": "from .codec import f\n",
    })
    assert cycles(root) == [["idrive.recording.codec", "idrive.recording.recorder", "idrive.recording.writer"]]
