"""The recorder's writer thread: the open MCAP file, its channels and schemas, flush and rotation.

Everything here runs on the ``mcap-writer`` thread (``Recorder._run``), never on the event loop:
closing a zstd chunk or finishing a file takes milliseconds. The only ways in are the queue's
items: messages, attachments, ``_RotateRequest`` and the stop marker.
"""

from __future__ import annotations

import contextlib
import errno
import os
import queue
import shutil
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import IO, Any, Protocol

from mcap.well_known import MessageEncoding, SchemaEncoding
from mcap.writer import CompressionType, Writer

from hal.clock import Clock
from idrive.recording import foxglove
from idrive.recording.codec import TypeCodec, codec_for

TOPIC_STATS = "/recorder/stats"
PROFILE = "idrive"
_STOP = object()  # the last item on the queue: finish the file, end the thread


class Owner(Protocol):
    """What the writer thread reads and sets on the recorder that owns it (``Recorder`` is one).

    A protocol, not the class: the recorder imports this module, so this module must not import it.
    """

    clock: Clock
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
    dropped: int
    failed: str | None
    files: list[Path]
    _q: queue.SimpleQueue[Any]
    _current: Path | None
    _path_for: Callable[[int, int], Path]
    _open_stream: Callable[[Path], IO[bytes]]

    def _fail(self, reason: str) -> None: ...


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
    """Written by the recorder itself at every flush: what it wrote and what it had to drop."""

    t: float  # clock time of the last message written
    wall_unix: float  # wall time of this flush (to relate a crash's loss to the kill time)
    file_index: int
    written: int  # messages written to this file
    dropped: int  # messages dropped since the start (queue full)
    queue_depth: int
    bytes: int


class _FileWriter:
    """The writer thread's state: the open file, its channels and schemas, flush and rotation."""

    def __init__(self, rec: Owner) -> None:
        self.rec = rec
        self.index = -1
        self.stream: IO[bytes] | None = None
        self.writer: Writer | None = None
        self.path: Path | None = None
        self.schemas: dict[str, int] = {}
        self.channels: dict[str, int] = {}
        self.written = 0
        self.first_ns: int | None = None
        self.last_ns = 0

    def run(self) -> None:
        rec = self.rec
        q = rec._q
        next_flush = time.monotonic() + rec.flush_s
        while True:
            timeout = max(0.0, next_flush - time.monotonic())
            try:
                item = q.get(timeout=timeout)
            except queue.Empty:
                item = None
            if item is _STOP:
                break
            if isinstance(item, _RotateRequest):
                self.rotate(item)
                continue
            if rec.failed is not None:
                continue  # drain and forget until close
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
                rec._fail(_disk_reason(exc, self.path))
        if rec.failed is None and self.writer is not None:
            try:
                self.finish()
            except OSError as exc:
                rec._fail(_disk_reason(exc, self.path))

    def open(self, unix_ns: int) -> None:
        rec = self.rec
        self.index += 1
        self.path = rec._path_for(self.index, unix_ns)
        self.check_free()
        self.stream = rec._open_stream(self.path)
        rec.files.append(self.path)
        rec._current = self.path
        w = Writer(self.stream, chunk_size=rec.chunk_size, compression=CompressionType.ZSTD,
                   index_types=rec.index_types)
        w.start(profile=PROFILE, library=f"idrive {rec.version}")
        self.writer = w
        self.schemas, self.channels = {}, {}
        self.written, self.first_ns = 0, None
        w.add_metadata("idrive", {
            "version": rec.version, "file_index": str(self.index), "wall_start_unix": f"{time.time():.6f}",
            "clock_wall_epoch": f"{rec.clock.wall_epoch:.6f}", "flush_s": str(rec.flush_s), **rec.extra_metadata,
        })
        w.add_attachment(unix_ns, unix_ns, "config.json", "application/json", rec.config_json.encode())
        if rec.mission_json is not None:
            w.add_attachment(unix_ns, unix_ns, "mission.json", "application/json", rec.mission_json.encode())
        self.stream.flush()

    def channel(self, topic: str, schema: TypeCodec | str) -> int:
        cid = self.channels.get(topic)
        if cid is not None:
            return cid
        assert self.writer is not None
        if isinstance(schema, str):
            name, data, meta = schema, foxglove.schema_bytes(schema), {}
        else:
            name, data, meta = schema.schema_name, schema.schema, {"python_type": schema.type_path}
        sid = self.schemas.get(name)
        if sid is None:
            sid = self.schemas[name] = self.writer.register_schema(name, SchemaEncoding.JSONSchema, data)
        cid = self.channels[topic] = self.writer.register_channel(topic, MessageEncoding.JSON, sid, meta)
        return cid

    def write(self, item: tuple[Any, ...]) -> None:
        assert self.writer is not None
        topic = item[0]
        if topic == "__attach__":
            _, name, data, ns = item
            self.writer.add_attachment(ns, ns, name, "application/json", data)
            return
        _, schema, data, log_ns, pub_ns, seq = item
        self.writer.add_message(self.channel(topic, schema), log_ns, data, pub_ns, seq)
        self.written += 1
        self.last_ns = log_ns
        if self.first_ns is None:
            self.first_ns = log_ns

    def rotate(self, req: _RotateRequest) -> None:
        """On request: finish this file (its stats first) and open the next one now."""
        rec = self.rec
        try:
            if rec.failed is not None:
                req.error = f"not recording: {rec.failed}"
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
            rec._fail(_disk_reason(exc, self.path))
            req.error = rec.failed or str(exc)
        finally:
            req.done.set()

    def stats(self) -> None:
        """Record what was written and dropped so far (``/recorder/stats``)."""
        rec = self.rec
        assert self.writer is not None and self.stream is not None
        stats = RecorderStats(self.last_ns / 1e9 - rec.clock.wall_epoch, time.time(), self.index, self.written,
                              rec.dropped, rec._q.qsize(), self.stream.tell())
        codec = codec_for(RecorderStats)
        self.writer.add_message(self.channel(TOPIC_STATS, codec), self.last_ns, codec.dump(stats), self.last_ns, 0)

    def tick(self) -> None:
        """Once a second: record the stats, close the chunk, check the disk, maybe rotate."""
        rec = self.rec
        assert self.writer is not None and self.stream is not None
        self.stats()
        size = self.stream.tell()
        self.writer.flush()
        if rec.fsync:
            with contextlib.suppress(OSError, AttributeError, ValueError):
                os.fsync(self.stream.fileno())
        self.check_free()
        age = (self.last_ns - (self.first_ns or self.last_ns)) / 1e9
        if (rec.rotate_bytes is not None and size >= rec.rotate_bytes) or (
                rec.rotate_s is not None and age >= rec.rotate_s):
            self.finish()

    def check_free(self) -> None:
        rec = self.rec
        if not rec.min_free_bytes or self.path is None:
            return
        try:
            free = shutil.disk_usage(self.path.parent).free
        except OSError:
            return
        if free < rec.min_free_bytes:
            raise OSError(errno.ENOSPC, f"only {free / 1e6:.1f} MB free, under the {rec.min_free_bytes / 1e6:.0f} "
                                        f"MB limit")

    def finish(self) -> None:
        if self.writer is not None:
            self.writer.finish()
        if self.stream is not None:
            if self.rec.fsync:
                with contextlib.suppress(OSError, AttributeError, ValueError):
                    self.stream.flush()
                    os.fsync(self.stream.fileno())
            self.stream.close()
        self.writer = self.stream = None
        self.rec._current = None

    def abandon(self) -> None:
        """After a failure: close the descriptor, leave the file as it is (``idrive log recover``)."""
        if self.stream is not None:
            with contextlib.suppress(Exception):
                self.stream.close()
        self.writer = self.stream = None
        self.rec._current = None


def _disk_reason(exc: OSError, path: Path | None) -> str:
    what = "disk full" if exc.errno in (errno.ENOSPC, errno.EDQUOT) else "write failed"
    return f"recording stopped: {what}: {path}: {exc.strerror or exc}"
