"""The README's ``idrive decode`` examples run on the captures in ``examples/``: each decodes
without a rejected frame, to the message kinds its device sends."""

from __future__ import annotations

import json
import re
import shlex

import pytest

from idrive.cli import main
from idrive.config import ROOT
from idrive.errors import Exit

README = (ROOT / "README.md").read_text()
EXAMPLES = sorted({m.group(1).strip() for m in re.finditer(r"^\.venv/bin/idrive (decode [^#\n]+)", README, re.M)})
KINDS = {  # what each device's capture must hold, at least
    "vn100": {"binary"},
    "roboteq": {"command", "reply"},
    "la25": {"command", "feedback"},
    "nmea": {"GGA", "GST", "PTNL,PJK"},
    "gsof": {"position_time", "local_zone", "sigma"},
}


def test_the_readme_has_a_decode_example_per_device() -> None:
    assert {shlex.split(e)[1] for e in EXAMPLES} == set(KINDS)


@pytest.mark.parametrize("example", EXAMPLES)
def test_each_readme_decode_example_runs(example: str, capsys: pytest.CaptureFixture[str],
                                         monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.chdir(ROOT)
    args = shlex.split(example)
    device = args[1]
    assert (ROOT / args[2]).stat().st_size < 16_000  # small, as shipped
    assert main([*args, "--stats"] if "--stats" not in args else args) == Exit.OK
    stats = json.loads(capsys.readouterr().out)
    assert KINDS[device] <= set(stats["counts"]), stats
    assert "error" not in stats["counts"] and stats["bytes"] == (ROOT / args[2]).stat().st_size
    assert main([a for a in args if a != "--stats"]) == Exit.OK
    lines = [json.loads(x) for x in capsys.readouterr().out.splitlines()]
    assert len(lines) == sum(stats["counts"].values())
    assert not [x for x in lines if "error" in x]
