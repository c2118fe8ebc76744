"""The recorder's writer thread: the open MCAP file, its channels and schemas, flush, rotation and outages.

Everything here runs on the ``mcap-writer`` thread (``Recorder._run``), never on the event loop:
closing a zstd chunk or finishing a file takes milliseconds. The only ways in are the queue's
items: messages, attachments, ``_RotateRequest`` and the stop marker.

An outage (a write that fails: ENOSPC, EDQUOT, EIO; or free space under the floor) does not end the
recording. The thread goes *down*: the file that failed keeps every record that reached it (the
``Sink`` never leaves half a record), the messages not yet on disk and those that keep coming are
held in memory (up to ``hold_bytes``; beyond, dropped and counted), the owner is told (``_down``:
``/recorder/state``, which the failsafe turns into a pause by default), and every ``retry_s`` the
thread tries again: free space back over the floor plus a tenth, the failed file sealed in place
(``seal``), a new file opened, the held messages written into it first. Then it is *up* again
(``_up``). Retention (``Retention``) runs whenever a file is closed and while down.
"""

from __future__ import annotations

import contextlib
import errno
import os
import queue
import shutil
import threading
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import IO, Any, Protocol

import structlog
from mcap.records import Channel, Schema
from mcap.well_known import MessageEncoding, SchemaEncoding
from mcap.writer import CompressionType

from hal.clock import Clock
from idrive.recording import foxglove, foxproto
from idrive.recording.codec import TypeCodec, codec_for
from idrive.recording.foxproto import FoxProto
from idrive.recording.mcapfast import FastWriter
from idrive.recording.pbcodec import ProtoCodec, proto_codec_for
from idrive.recording.retention import Retention
from idrive.recording.seal import SealError, SealHints, seal

log = structlog.get_logger("idrive.recorder")

TOPIC_STATS = "/recorder/stats"
PROFILE = "idrive"
_STOP = object()  # the last item on the queue: finish the file, end the thread


class Owner(Protocol):
    """What the writer thread reads and sets on the recorder that owns it (``Recorder`` is one).

    A protocol, not the class: the recorder imports this module, so this module must not import it.
    """

    clock: Clock
    binary: bool  # the protobuf encoding (else JSON): the stats' too
    config_json: str
    mission_json: str | None
    extra_metadata: dict[str, str]
    version: str
    flush_s: float
    fsync: bool
    chunk_size: int
    index_types: Any
    rotate_bytes: int | None
    rotate_s: float | None
    min_free_bytes: int
    retry_s: float
    hold_bytes: int
    retention: Retention | None
    dropped: int
    failed: str | None
    state: str
    files: list[Path]
    _q: queue.SimpleQueue[Any]
    _current: Path | None
    _path_for: Callable[[int, int], Path]
    _open_stream: Callable[[Path], IO[bytes]]
    _free_bytes: Callable[[Path], int]

    def _fail(self, reason: str) -> None: ...
    def _state(self, state: str, reason: str, path: Path | None, held: int) -> None: ...


class FreeSpaceLow(OSError):
    """Free space under the floor: nothing failed yet, so the open file is finished cleanly first."""


class RecorderError(RuntimeError):
    """A request the recorder cannot serve (not started, stopped, or no answer from its thread)."""


class _RotateRequest:
    """``rotate()``'s message to the writer thread, and the thread's answer."""

    def __init__(self) -> None:
        self.done = threading.Event()
        self.closed: Path | None = None
        self.error: str | None = None


@dataclass(frozen=True, slots=True)
class RecorderStats:
    """Written by the recorder itself at every flush: what it wrote, dropped, and what the disk did to it."""

    t: float  # clock time of the last message written
    wall_unix: float  # wall time of this flush (to relate a crash's loss to the kill time)
    file_index: int
    written: int  # messages written to this file
    dropped: int  # messages dropped since the start (queue full, or over the hold while down)
    queue_depth: int
    bytes: int
    faults: int = 0  # outages (a write failed: disk full, I/O error; or the free-space floor) since the start
    retries: int = 0  # attempts to write again that failed too, since the start
    down_s: float = 0.0  # wall seconds spent unable to write, since the start
    last_fault: str = ""  # the last failure's reason
    deleted: int = 0  # recordings deleted by the retention policy since the start


class _FileWriter:
    """The writer thread's state: the open file, its channels and schemas, flush, rotation, outages."""

    def __init__(self, rec: Owner) -> None:
        self.rec = rec
        self.index = -1
        self.stream: IO[bytes] | None = None
        self.writer: FastWriter | None = None
        self.path: Path | None = None
        self.schemas: dict[tuple[str, bool], int] = {}  # (schema name, protobuf) -> id
        self.channels: dict[tuple[str, bool], int] = {}  # (topic, protobuf) -> id
        self.by_schema: dict[tuple[str, int], int] = {}  # (topic, id of the codec or name) -> id: the hot path's
        self.written = 0
        self.durable = 0  # messages of this file (not counting its own stats) known to be on disk
        self.first_ns: int | None = None
        self.last_ns = 0
        # outages
        self.down: str | None = None  # why the thread cannot write (None: it writes)
        # (item, channel id, log time): given to the Writer, not known to be on disk yet; item None: a stats
        # message, channel id -1: an attachment
        self.unconfirmed: list[tuple[tuple[Any, ...] | None, int, int]] = []
        self.records: dict[str, list[Any]] = {"schemas": [], "channels": []}  # what this file registered
        self.on_disk: dict[int, int] = {}  # channel id -> messages known to be on disk
        self.on_disk_ns = (0, 0)
        self.held: deque[tuple[Any, ...]] = deque()
        self.held_bytes = 0
        self.unsealed: dict[Path, SealHints] = {}  # files a failure left open-ended, to seal when there is room
        self.faults = 0
        self.retries = 0
        self.last_fault = ""
        self.down_since = 0.0
        self.down_total_s = 0.0
        self.next_retry = 0.0
        self.deleted = 0
        self.latched: dict[str, tuple[Any, ...]] = {}  # topic -> its last latched message (Recorder.latch)

    # ---- the loop ------------------------------------------------------------------------------
    def run(self) -> None:
        rec = self.rec
        q = rec._q
        next_flush = time.monotonic() + rec.flush_s
        self.prune()
        batch_s = getattr(rec, "batch_s", 0.0)
        while True:
            due = min(next_flush, self.next_retry) if self.down is not None else next_flush
            try:
                item = q.get_nowait()
            except queue.Empty:
                # Drained: rest a little before waiting, so the next wake-up takes a batch (the control
                # loop then hands the interpreter lock over ~20 times a second, not once per message).
                if batch_s > 0:
                    time.sleep(batch_s)
                try:
                    item = q.get(timeout=max(0.0, due - time.monotonic()))
                except queue.Empty:
                    item = None
            if item is _STOP:
                break
            if isinstance(item, _RotateRequest):
                self.rotate(item)
                continue
            if rec.failed is not None:
                continue  # drain and forget until close
            if self.down is not None:
                if item is not None:
                    self.hold([item])
                if time.monotonic() >= self.next_retry:
                    self.try_resume()
                continue
            try:
                if item is not None:
                    if self.writer is None:
                        self.open(item[3])
                    self.write(item)
                if time.monotonic() >= next_flush:
                    next_flush = time.monotonic() + rec.flush_s
                    if self.writer is not None:
                        self.tick()
            except OSError as exc:
                self.fault(exc)
        if self.down is not None and rec.failed is None:
            self.try_resume()  # a last chance for what is held
            if self.down is not None and self.held:
                rec.dropped += len(self.held)
                log.error("recording_lost_at_close", messages=len(self.held), reason=self.down)
        if rec.failed is None and self.writer is not None:
            try:
                self.finish()
            except OSError as exc:
                self.fault(exc)
                rec.dropped += len(self.held)  # no next file to write them to
        self.seal_pending()

    # ---- one file --------------------------------------------------------------------------------
    def open(self, unix_ns: int) -> None:
        rec = self.rec
        path = rec._path_for(self.index + 1, unix_ns)
        self.check_free(path.parent)
        self.index += 1
        self.path = path
        self.stream = rec._open_stream(self.path)
        rec.files.append(self.path)
        rec._current = self.path
        w = FastWriter(self.stream, chunk_size=rec.chunk_size, compression=CompressionType.ZSTD,
                       index_types=rec.index_types, zstd_level=getattr(rec, "zstd_level", 3))
        self.writer = w
        self.schemas, self.channels, self.by_schema = {}, {}, {}
        self.written, self.durable, self.first_ns, self.unconfirmed = 0, 0, None, []
        self.records, self.on_disk, self.on_disk_ns = {"schemas": [], "channels": []}, {}, (0, 0)
        w.start(profile=PROFILE, library=f"idrive {rec.version}")
        w.add_metadata("idrive", {
            "version": rec.version, "file_index": str(self.index), "wall_start_unix": f"{time.time():.6f}",
            "clock_wall_epoch": f"{rec.clock.wall_epoch:.6f}", "flush_s": str(rec.flush_s), **rec.extra_metadata,
        })
        w.add_attachment(unix_ns, unix_ns, "config.json", "application/json", rec.config_json.encode())
        if rec.mission_json is not None:
            w.add_attachment(unix_ns, unix_ns, "mission.json", "application/json", rec.mission_json.encode())
        for topic, schema, data, *_rest in list(self.latched.values()):  # every file opens with them
            self.write((topic, schema, data, unix_ns, unix_ns, 0))
        self.stream.flush()
        if rec.state == "idle":  # the first file: recording has begun
            rec._state("recording", "", self.path, 0)

    def channel(self, topic: str, schema: TypeCodec | ProtoCodec | FoxProto | str) -> int:
        """The channel of ``topic`` in this encoding (registered with its schema on first use). A
        topic has one channel per encoding: a message its protobuf codec could not take goes out in
        JSON on a second channel of the same topic, never as JSON on the protobuf one."""
        fast = self.by_schema.get((topic, id(schema)))
        if fast is not None:
            return fast
        binary = isinstance(schema, ProtoCodec | FoxProto)
        key = (topic, binary)
        cid = self.channels.get(key)
        if cid is not None:
            self.by_schema[(topic, id(schema))] = cid
            return cid
        assert self.writer is not None
        meta: dict[str, str]
        if isinstance(schema, str):
            name, data, meta = schema, foxglove.schema_bytes(schema), {}
        elif isinstance(schema, FoxProto):
            name, data, meta = schema.name, foxproto.schema_bytes(schema.name), {}
        else:
            name, data, meta = schema.schema_name, schema.schema, {"python_type": schema.type_path}
        s_enc, m_enc = ((SchemaEncoding.Protobuf, MessageEncoding.Protobuf) if binary
                        else (SchemaEncoding.JSONSchema, MessageEncoding.JSON))
        sid = self.schemas.get((name, binary))
        if sid is None:
            sid = self.schemas[(name, binary)] = self.writer.register_schema(name, s_enc, data)
            self.records["schemas"].append(Schema(id=sid, name=name, encoding=s_enc, data=data))
        cid = self.channels[key] = self.writer.register_channel(topic, m_enc, sid, meta)
        self.records["channels"].append(Channel(id=cid, topic=topic, message_encoding=m_enc,
                                                schema_id=sid, metadata=dict(meta)))
        return cid

    def write(self, item: tuple[Any, ...]) -> None:
        assert self.writer is not None and self.stream is not None
        topic = item[0]
        if topic == "__attach__":  # written at once, outside the chunk: on disk when the call returns
            _, name, data, ns = item
            try:
                self.writer.add_attachment(ns, ns, name, "application/json", data)
            except OSError:
                self.unconfirmed.append((item, -1, 0))
                raise
            return
        if len(item) > 6:  # latched: written again at the start of every later file
            self.latched[topic] = item[:6]
        schema, log_ns = item[1], item[3]
        cid = self.by_schema.get((topic, id(schema)))
        if cid is None:
            cid = self.channel(topic, schema)
        self.unconfirmed.append((item, cid, log_ns))
        w = self.writer
        try:
            chunk_out = w.put(cid, log_ns, item[2], item[4], item[5])
        except OSError:
            if w.chunk_from is not None and self.stream.tell() != w.chunk_from:
                self.confirm()  # the chunk got out, what failed came after it (its indexes)
            raise
        self.written += 1
        self.last_ns = log_ns
        if self.first_ns is None:
            self.first_ns = log_ns
        if chunk_out:  # the chunk (this message and those before it) reached the file
            self.confirm()

    def confirm(self) -> None:
        """Everything given to the Writer is on disk now (a chunk closed, or a flush)."""
        t0, t1 = self.on_disk_ns
        for item, cid, ns in self.unconfirmed:
            if cid < 0:
                continue
            self.on_disk[cid] = self.on_disk.get(cid, 0) + 1
            t0, t1 = (min(t0, ns) if t0 else ns), max(t1, ns)
            self.durable += item is not None
        self.on_disk_ns = (t0, t1)
        self.unconfirmed = []

    def rotate(self, req: _RotateRequest) -> None:
        """On request: finish this file (its stats first) and open the next one now."""
        rec = self.rec
        try:
            if rec.failed is not None:
                req.error = f"not recording: {rec.failed}"
                return
            if self.down is not None:
                req.error = f"not recording: {self.down} (retrying every {rec.retry_s:g} s)"
                return
            if self.writer is None and self.path is None:
                req.error = "nothing recorded yet: no file to close"
                return
            closed = self.path
            if self.writer is not None:
                self.stats()
                self.finish()
            self.open(self.last_ns or time.time_ns())
            req.closed = closed
        except OSError as exc:
            self.fault(exc)
            req.error = f"not recording: {self.down or exc}"
        finally:
            req.done.set()

    def stats(self) -> None:
        """Record what was written and dropped so far (``/recorder/stats``)."""
        rec = self.rec
        assert self.writer is not None and self.stream is not None
        stats = RecorderStats(self.last_ns / 1e9 - rec.clock.wall_epoch, time.time(), self.index, self.written,
                              rec.dropped, rec._q.qsize(), self.stream.tell(), self.faults, self.retries,
                              round(self.down_total_s, 6), self.last_fault, self.deleted)
        codec: TypeCodec | ProtoCodec | None = proto_codec_for(RecorderStats) if rec.binary else None
        if codec is None:
            codec = codec_for(RecorderStats)
        cid = self.channel(TOPIC_STATS, codec)
        self.unconfirmed.append((None, cid, self.last_ns))
        self.writer.add_message(cid, self.last_ns, codec.dump(stats), self.last_ns, 0)

    def tick(self) -> None:
        """Once a second: record the stats, close the chunk, check the disk, maybe rotate."""
        rec = self.rec
        assert self.writer is not None and self.stream is not None
        self.stats()
        size = self.stream.tell()
        self.writer.flush()
        if rec.fsync:
            with contextlib.suppress(AttributeError, ValueError):
                os.fsync(self.stream.fileno())  # EIO here is a write error like any other
        self.confirm()
        slims = getattr(rec, "slims", None)
        if slims is not None:
            slims.pump()  # a copy ended? start the next one waiting
        self.check_free(self.path.parent if self.path is not None else None)
        age = (self.last_ns - (self.first_ns or self.last_ns)) / 1e9
        if (rec.rotate_bytes is not None and size >= rec.rotate_bytes) or (
                rec.rotate_s is not None and age >= rec.rotate_s):
            self.finish()

    def check_free(self, where: Path | None, extra: int = 0) -> None:
        rec = self.rec
        if not rec.min_free_bytes or where is None:
            return
        try:
            free = rec._free_bytes(where)
        except OSError:
            return
        if free < rec.min_free_bytes + extra:
            raise FreeSpaceLow(errno.ENOSPC, f"only {free / 1e6:.1f} MB free, under the "
                                             f"{(rec.min_free_bytes + extra) / 1e6:.0f} MB limit")

    def finish(self, slim: bool = True) -> None:
        """Close the file whole (its last chunk, summary, indexes); ``slim``: then queue its slim copy
        (``[recorder] slim``; not on the way down for lack of space, which a copy would only use up)."""
        closed = self.path if self.stream is not None else None
        if self.writer is not None:
            self.writer.flush()  # the last chunk first: once it is out, a failing summary costs no message
            self.confirm()
            self.writer.finish()
        if self.stream is not None:
            if self.rec.fsync:
                with contextlib.suppress(AttributeError, ValueError):
                    self.stream.flush()
                    os.fsync(self.stream.fileno())
            self.stream.close()
        self.confirm()
        self.writer = self.stream = None
        self.rec._current = None
        self.prune()
        slims = getattr(self.rec, "slims", None)
        if slim and slims is not None and closed is not None:
            slims.start(closed)

    def abandon(self) -> None:
        """After a failure: close the descriptor, leave the file as it is (``idrive log recover``)."""
        if self.stream is not None:
            with contextlib.suppress(Exception):
                self.stream.close()
        self.writer = self.stream = None
        self.rec._current = None

    # ---- outages ---------------------------------------------------------------------------------
    def fault(self, exc: OSError) -> None:
        """A write failed: keep what is not on disk, leave the file for sealing, go down."""
        rec = self.rec
        reason = _disk_reason(exc, self.path)
        if isinstance(exc, FreeSpaceLow) and self.writer is not None:
            with contextlib.suppress(OSError):
                self.finish(slim=False)  # under the floor, not out of space: the file ends whole (summary, indexes)
        pending = [item for item, _cid, _ns in self.unconfirmed if item is not None]
        self.unconfirmed = []
        failed = self.path if self.writer is not None else None
        self.abandon()
        if failed is not None and failed.exists():
            if self.durable == 0 and failed in rec.files:  # nothing of value in it: it goes, and its name
                with contextlib.suppress(OSError):
                    failed.unlink()
                rec.files.remove(failed)
                self.index -= 1
            elif failed not in self.unsealed:
                self.unsealed[failed] = SealHints(tuple(self.records["schemas"]), tuple(self.records["channels"]),
                                                  dict(self.on_disk), *self.on_disk_ns)
        self.path = None
        self.held.extendleft(reversed(pending))  # they come first: they are the oldest
        self.held_bytes += sum(_size(it) for it in pending)
        self.last_fault = reason
        now = time.monotonic()
        self.next_retry = now + rec.retry_s
        if self.down is None:
            self.faults += 1
            self.down_since = now
            self.down = reason
            log.error("recording_down", reason=reason, file=str(failed), held=len(self.held))
            rec._state("down", reason, failed, len(self.held))
        else:
            self.retries += 1
            self.down = reason

    def hold(self, items: list[tuple[Any, ...]]) -> None:
        for item in items:
            size = _size(item)
            if self.held_bytes + size > self.rec.hold_bytes:
                self.rec.dropped += 1
                continue
            self.held.append(item)
            self.held_bytes += size

    def try_resume(self) -> None:
        """Room again? Seal the failed file, open a new one, write what was held into it first."""
        rec = self.rec
        self.next_retry = time.monotonic() + rec.retry_s
        self.prune()
        try:
            self.check_free(Path(rec._path_for(self.index + 1, time.time_ns())).parent,
                            extra=rec.min_free_bytes // 10)  # a tenth over the floor: no flapping at its edge
        except OSError as exc:
            self.down = _disk_reason(exc, None)
            return
        self.seal_pending()
        items = list(self.held)
        ns = next((it[3] for it in items if len(it) > 3), time.time_ns())
        try:
            self.open(ns)
        except OSError as exc:
            self.fault(exc)
            return
        self.held, self.held_bytes = deque(), 0
        down_s = time.monotonic() - self.down_since
        done = 0
        try:
            for item in items:
                self.write(item)
                done += 1
            assert self.writer is not None and self.stream is not None
            self.writer.flush()
            if rec.fsync:
                with contextlib.suppress(AttributeError, ValueError):
                    os.fsync(self.stream.fileno())
            self.confirm()
        except OSError as exc:
            self.fault(exc)  # what did not reach the disk is held again (items[done] with it)...
            self.hold(items[done + 1:])  # ... and the rest after it, in order
            return
        self.down = None
        self.down_total_s += down_s
        assert self.path is not None
        log.info("recording_resumed", file=str(self.path), held=len(items), down_s=round(down_s, 3))
        rec._state("recording", f"resumed after {down_s:.1f} s down ({self.last_fault})", self.path, len(items))

    def seal_pending(self) -> None:
        for path, hints in list(self.unsealed.items()):
            try:
                res = seal(path, fsync=self.rec.fsync, hints=hints)
            except OSError as exc:
                log.warning("seal_failed", file=str(path), error=exc.strerror or str(exc))
                continue
            except SealError as exc:
                log.error("seal_refused", file=str(path), error=str(exc))
            else:
                log.info("sealed", file=str(path), messages=res.messages, cut_bytes=res.cut_bytes)
            del self.unsealed[path]

    def prune(self) -> None:
        ret = self.rec.retention
        if ret is None or not ret.active:
            return
        protect = [p for p in (self.path, *self.unsealed) if p is not None]

        def note(path: Path, what: str) -> None:
            log.info("retention", file=str(path), action=what)

        self.deleted += len(ret.apply(protect, on_delete=note))


def _size(item: tuple[Any, ...]) -> int:
    return len(item[2]) + 64 if len(item) > 2 and isinstance(item[2], bytes | bytearray) else 64


def free_bytes(path: Path) -> int:
    return shutil.disk_usage(path).free


def _disk_reason(exc: OSError, path: Path | None) -> str:
    what = "disk full" if exc.errno in (errno.ENOSPC, errno.EDQUOT) else "write failed"
    where = f"{path}: " if path is not None else ""
    return f"recording stopped: {what}: {where}{exc.strerror or exc}"
