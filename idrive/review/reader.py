"""One pass over a recording, through damage: the records, what could not be read, and the file's own counts.

Everything in ``idrive log`` reads through here (``scan``), on ``idrive.recording.mcapwalk``: record
by record, because a file killed mid-write has no footer and no summary (``make_reader`` cannot open
it, libraries.md §1), and a file with a bad sector in the middle must not stop at it: the walk
verifies each chunk and resynchronises after damage, so every intact record is read, before and
after, and what was skipped is said (``Recording.skipped``). Channels and schemas come from the
records, and from the file's summary when it has one (a damaged chunk may have held a channel's only
definition). A file that is not MCAP at all is an ``InputError`` naming it: every ``log`` verb exits 2.
"""

from __future__ import annotations

import contextlib
import json
import mmap
import os
from collections.abc import Callable, Iterator
from contextvars import ContextVar
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO, Any

from mcap.reader import make_reader
from mcap.records import Attachment, Channel, Chunk, DataEnd, Footer, Message, Metadata, Schema, Statistics

from idrive.console.progress import Progress
from idrive.errors import InputError
from idrive.recording.mcapwalk import NotMcap, Skipped, Walk, check_magic

RECOVER_METADATA = "idrive.recover"  # what ``recover`` could not copy, written into the copy


@dataclass
class Recording:
    """What a pass over a file found: its records, what could not be read, and where reading ended."""

    path: Path
    schemas: dict[int, Schema] = field(default_factory=dict)
    channels: dict[int, Channel] = field(default_factory=dict)
    attachments: dict[str, bytes] = field(default_factory=dict)
    metadata: dict[str, dict[str, str]] = field(default_factory=dict)
    messages: int = 0
    complete: bool = False  # footer reached
    error: str | None = None
    end_offset: int = 0
    skipped: list[Skipped] = field(default_factory=list)  # damaged spans, in file order
    orphans: int = 0  # messages read whose channel is defined nowhere readable
    statistics: Statistics | None = None  # the file's own counts, when its summary is intact

    def attachment_json(self, name: str) -> Any:
        data = self.attachments.get(name)
        return json.loads(data) if data else None

    @property
    def partial(self) -> bool:
        """Not all of the recording was read: damage, a missing end, or a recovered copy of such a file."""
        return bool(self.skipped) or not self.complete or bool(self.recovered_gaps)

    @property
    def damaged(self) -> bool:
        """This file could not be read whole (a damaged span, or no footer). A copy ``recover`` wrote is
        whole, so not damaged, though it is ``partial``: its source's holes are in it."""
        return bool(self.skipped) or not self.complete

    @property
    def recovered_gaps(self) -> list[tuple[int, int]]:
        """For a copy written by ``recover``: the (after, before) log times (ns) of what its source lost."""
        meta = self.metadata.get(RECOVER_METADATA, {})
        out = []
        for part in filter(None, meta.get("gaps_ns", "").split(";")):
            with contextlib.suppress(ValueError):
                a, b = part.split("-")
                out.append((int(a), int(b)))
        return out

    @property
    def gaps(self) -> list[tuple[int, int]]:
        """Every hole in the record, as the log times (ns) either side: this file's damage and its source's."""
        own = [(s.after_ns, s.before_ns) for s in self.skipped]
        return sorted(self.recovered_gaps + own)

    def lost_messages(self) -> int | None:
        """Messages the file's own summary counts and the read did not find (None: no summary to tell)."""
        if self.statistics is None:
            return None
        return max(0, self.statistics.message_count - self.messages)


def open_recording(path: str | Path) -> IO[bytes]:
    """The file, opened for reading, known to start like an MCAP file; else an ``InputError`` saying why."""
    try:
        f = open(path, "rb")  # noqa: SIM115
    except OSError as exc:
        raise InputError(str(path), [f"cannot read: {exc.strerror or exc}"]) from None
    try:
        check_magic(f.read(8), "the file")
    except NotMcap as exc:
        f.close()
        raise InputError(str(path), [str(exc)]) from None
    f.seek(0)
    return f


_READS: ContextVar[list[Recording] | None] = ContextVar("recordings_read", default=None)


@contextlib.contextmanager
def reads() -> Iterator[list[Recording]]:
    """Every recording ``scan`` reads while this is open: how a verb learns that its input was damaged
    (exit 6) whatever it computed from it, without reading the file a second time."""
    seen: list[Recording] = []
    token = _READS.set(seen)
    try:
        yield seen
    finally:
        _READS.reset(token)


def _summary_of(f: IO[bytes]) -> Any:
    """The file's summary section, if its footer and summary are intact (else None)."""
    try:
        return make_reader(f).get_summary()
    except Exception:  # a truncated or damaged end: no summary, which is what we are here for
        return None


def scan(path: str | Path, on_message: Callable[[Recording, Channel, Message], None] | None = None,
         validate_crcs: bool = True, on_record: Callable[[Any], None] | None = None) -> Recording:
    """One pass over every intact record; never raises for a damaged file (``skipped`` says what was
    not read, ``error`` sums it up). ``on_record`` gets the data section's records, a chunk's one by one."""
    rec = Recording(Path(path))
    with open_recording(path) as f:
        summary = _summary_of(f)
        if summary is not None:
            rec.schemas.update(summary.schemas)
            rec.channels.update(summary.channels)
            rec.statistics = summary.statistics
        size = os.fstat(f.fileno()).st_size
        progress = Progress(size, f"reading {Path(path).name}", min_total=5_000_000)
        with mmap.mmap(f.fileno(), 0, access=mmap.ACCESS_READ) as buf:
            walk = Walk(buf, validate_crcs=validate_crcs, name=str(path))
            in_data = True
            for i, item in enumerate(walk):
                r = item.record
                if isinstance(r, DataEnd):
                    in_data = False
                elif isinstance(r, Footer):
                    rec.complete = True
                if not in_data:
                    continue
                for inner in item.inner if isinstance(r, Chunk) else [r]:
                    _take(rec, inner, on_message, on_record)
                if i % 200 == 0:
                    progress.update(item.offset)
            rec.skipped = walk.skipped
            rec.end_offset = walk.end_offset
        progress.close()
    if rec.skipped:
        first = rec.skipped[0]
        more = f" (and {len(rec.skipped) - 1} more damaged spans)" if len(rec.skipped) > 1 else ""
        rec.error = f"skipped {first.describe()}{more}"
    elif not rec.complete:
        rec.error = f"the file ends at byte {rec.end_offset} without its footer (truncated)"
    seen = _READS.get()
    if seen is not None:
        seen.append(rec)
    return rec


def _take(rec: Recording, r: Any, on_message: Callable[[Recording, Channel, Message], None] | None,
          on_record: Callable[[Any], None] | None) -> None:
    if isinstance(r, Message):
        ch = rec.channels.get(r.channel_id)
        if ch is None:
            rec.orphans += 1
            return
        rec.messages += 1
        if on_record is not None:
            on_record(r)
        if on_message is not None:
            on_message(rec, ch, r)
        return
    if isinstance(r, Schema):
        rec.schemas[r.id] = r
    elif isinstance(r, Channel):
        rec.channels[r.id] = r
    elif isinstance(r, Attachment):
        rec.attachments[r.name] = r.data
    elif isinstance(r, Metadata):
        rec.metadata[r.name] = dict(r.metadata)
    if on_record is not None:
        on_record(r)


def skipped_report(rec: Recording) -> list[dict[str, Any]]:
    """The damaged spans, for people: where, how big, why, and the run's time either side (s)."""
    epoch = epoch_of(rec)
    return [{"offset": s.offset, "bytes": s.length, "reason": s.reason,
             "after_s": round(s.after_ns / 1e9 - epoch, 6) if s.after_ns else None,
             "before_s": round(s.before_ns / 1e9 - epoch, 6) if s.before_ns else None} for s in rec.skipped]


def epoch_of(rec: Recording) -> float:
    return float(rec.metadata.get("idrive", {}).get("clock_wall_epoch", 0.0))
