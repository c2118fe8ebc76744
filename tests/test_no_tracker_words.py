"""No pointer into a bug database in the tree: code, docs, configs and tests say the reason itself.

A reader of this repository on the tablet, or of a copy handed to a field engineer, has the files and
nothing else: a number to look up in some project's list of reports is a reason they cannot read. This
walks every file git knows (tracked, and new ones not ignored), text only, and names each offending
line. The words are spelled here in pieces so that this file does not match itself.
"""

from __future__ import annotations

import re
import shutil
import subprocess
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
THIS = Path(__file__).resolve()
MAX_BYTES = 4_000_000  # a text file bigger than this is data, not prose

_ISSUE = "iss" + "ue"
_TRACKER = "trac" + "ker"
_TICKET = "tick" + "et"
PATTERN = re.compile(
    "|".join([
        rf"\b{_ISSUE}s?\s*[-#:]?\s*\d",  # a number: "<word> 15", "<word>-15", "<word> #33", "<word>s 12"
        rf"\b{_ISSUE}:",  # a label: "(<word>: navigation)"
        rf"\b{_ISSUE}'s\b",  # the possessive: "<word>'s goal"
        rf"\bthe {_ISSUE}s?\b",  # "the <word> names", "the <word>s"
        rf"\b(?:this|that|own) {_ISSUE}\b",  # "its own <word>", "this <word>"
        rf"\b{_TRACKER}\b",  # the database itself (the plural is the code's own word for state it follows)
        rf"\b{_TICKET}s?\b",
    ]),
    re.IGNORECASE,
)


def offending(text: str) -> list[tuple[int, str]]:
    """(line number, line) of each line with a pointer into a bug database."""
    return [(n, line.strip()) for n, line in enumerate(text.splitlines(), 1) if PATTERN.search(line)]


@pytest.mark.parametrize("line", [
    f"Goals ({_ISSUE} 15): 1 % of a core",
    f"{_ISSUE.title()} 16 asked for the SDK",
    f"the {_ISSUE}-15 set-up itself",
    f"pyserial-asyncio-fast {_ISSUE} #33",
    f"Row following ({_ISSUE}: navigation).",
    f"each rule the {_ISSUE} names holds",
    f"paper-turn's two (the {_ISSUE}'s table has them)",
    f"# the MCAP recorder (its own {_ISSUE})",
    f"see the {_TRACKER}",
    f"fixed in {_TICKET} 4",
    f"{_ISSUE.upper()}S 12 AND 13",
])
def test_a_pointer_into_a_bug_database_is_found(line: str) -> None:
    assert offending(line) == [(1, line)]


@pytest.mark.parametrize("line", [
    f"Actions are names; ``fsm`` maps each to the commands it {_ISSUE}s. No I/O here.",
    f"resuming re-{_ISSUE}s the current phase from the measured state",
    f"the daemon {_ISSUE}s a stop to every device at once",
    f"an {_ISSUE} with the port: the kernel holds its bytes",
    f"from the devices, through the supervisor's {_TRACKER}s",
    f"{_ISSUE}d 3 commands in 20 ms",
])
def test_the_word_in_plain_english_is_left_alone(line: str) -> None:
    assert offending(line) == []


def _files() -> list[Path]:
    if shutil.which("git") is None or not (ROOT / ".git").exists():
        pytest.skip("not a git checkout: nothing says which files are the project's")
    out = subprocess.run(["git", "ls-files", "-z", "--cached", "--others", "--exclude-standard"], cwd=ROOT,
                         capture_output=True, check=True, timeout=60).stdout
    return [ROOT / name for name in out.decode().split("\0") if name]


def test_no_file_points_into_a_bug_database() -> None:
    found = []
    checked = 0
    for path in _files():
        if path.resolve() == THIS or not path.is_file() or path.stat().st_size > MAX_BYTES:
            continue  # this file's own examples; a file git lists but the work tree no longer has
        raw = path.read_bytes()
        if b"\0" in raw[:8192]:
            continue  # binary: a capture, an image
        try:
            text = raw.decode()
        except UnicodeDecodeError:
            continue
        checked += 1
        found += [f"{path.relative_to(ROOT)}:{n}: {line[:140]}" for n, line in offending(text)]
    assert checked > 100  # the walk saw the tree, not an empty listing
    assert not found, "say the reason itself, not where a report of it lives:\n" + "\n".join(found)
