"""Every bus message to MCAP: one listener, a bounded queue, and a writer thread.

The listener runs inside ``Bus.publish`` on the control loop, so it only stamps the message,
encodes it (one compiled encoder per type: protobuf ~1 µs, JSON ~2 µs) and puts it on a queue; a full queue
drops the message and counts it (the count is itself recorded on ``/recorder/stats``); on
virtual time (a simulation) it makes the loop wait for the writer instead, time standing still. The mcap
``Writer`` runs in its own thread: closing a zstd chunk takes 2–9 ms, which on the loop would land
on the control loop's timing. The thread closes the chunk every ``flush_s`` (``[recorder] chunk_s``, 1 s;
``Writer.flush``, fsync'd when ``fsync``), so a SIGKILL or a power cut loses at most that much;
``idrive log recover`` salvages the rest.

Files rotate by size and by age, and on request (``rotate()``, the daemon's ``log.rotate``): the
writer thread finishes the file it has open (summary, indexes) and opens the next, in queue order,
so no message falls between the two files.

A write that fails (ENOSPC, EIO...) or free space under the floor does not end the recording: the
recorder goes *down* (``/recorder/state``, a ``RecorderState``; the supervisor's failsafe turns it into
the ``recorder_down`` condition, a pause by default, and ``status`` shows it), holds what it cannot
write in memory, retries every ``retry_s``, and when the disk has room again seals the failed file in
place and goes on in a new one, the held messages first (``idrive.recording.writer``). Only the
writer thread dying stops it for good (``failed``, ``on_fault``). It never raises into the daemon.
Files are created 0640 (``Sink``); ``retention`` deletes the oldest closed recordings first. With
``[recorder] slim`` each closed file gets its uplink copy beside it (``idrive.recording.slimjob``: ``idrive
log slim`` in a niced child process, so the control loop never waits for it nor competes for the lock).

Channels: one per topic, in the ``[recorder] encoding``: protobuf by default (``idrive.recording.pbcodec``:
the message type ``idrive.<Type>`` of each dataclass, its schema a self-contained FileDescriptorSet that
Foxglove and the mcap tools read; raw frames as their bytes; float32 where the sensor sends float32; a
fault's values a map), or JSON (a JSON Schema per type, ``idrive.recording.codec``). Foxglove's well-known
schemas where they fit (``/pose`` foxglove.PoseInFrame, ``/tf`` foxglove.FrameTransform, ``/log``
foxglove.Log; when ``[field] geo_origin`` geo-references the local grid, ``/position/location``
foxglove.LocationFix at the prism's rate and ``/field/rows`` foxglove.GeoJSON, the mission's rows, latched),
in the same encoding (``idrive.recording.foxproto``). Every topic, the recorder's own ``/recorder/state``
and ``/recorder/stats`` too, is in the encoding asked for: a reader that knows only protobuf reads a whole
protobuf recording. Only a message its protobuf encoder refuses (a value of the wrong type) goes out in JSON,
on a second channel of its topic (``_json_of``). A message's MCAP log time is its own time when it reached
the recorder within a millisecond of it (``LOG_TIME_SNAP_NS``), its sequence 0 (``SEQUENCE``). Every file
carries the config, the mission and the software version as attachments and metadata.

Size (``idrive bench``): at full rates on real drivers, JSON was 120-130 MB per field hour and
protobuf is about 93. What is left is noise: the VN-100's raw packets alone compress to about 20 MB/h at
best (float32 noise does not compress; xz does no better), its decoded twin ``/imu/imu`` as much again.
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import queue
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import IO, Any

import structlog
from mcap.writer import IndexType

from hal.clock import Clock
from hal.messages import PrismFix
from idrive.config import RecorderConfig
from idrive.control.records import (
    TOPIC_FAULT,
    TOPIC_LOG,
    TOPIC_POSE,
    TOPIC_RECORDER,
    FaultRecord,
    LogRecord,
    MissionRecord,
    PoseRecord,
    RecorderState,
)
from idrive.recording import geo
from idrive.recording.codec import TypeCodec, codec_for
from idrive.recording.config import recorder_config
from idrive.recording.pbcodec import ProtoCodec, proto_codec_for
from idrive.recording.retention import Retention
from idrive.recording.sink import Sink
from idrive.recording.slimjob import SlimJobs
from idrive.recording.views import TOPIC_FIELD_ROWS, TOPIC_POSE_INVALID, TOPIC_TF, FoxgloveViews
from idrive.recording.writer import (
    _STOP,
    RecorderError,
    _FileWriter,
    _RotateRequest,
    free_bytes,
)

log = structlog.get_logger("idrive.recorder")

DAEMON_BATCH_S = 0.25  # the daemon's writer thread rests this long after draining the queue
# At stop, how long the daemon waits for the last file's slim copy: systemd's TimeoutStopSec is 15 s; a
# copy not done by then is killed with the unit, and the next start writes it (SlimJobs.catch_up).
SLIM_STOP_WAIT_S = 10.0
VIRTUAL_QUEUE_MAX = 20_000  # the queue's bound on virtual time, where a full queue waits instead of dropping
__all__ = ["TOPIC_FIELD_ROWS", "TOPIC_POSE_INVALID", "TOPIC_TF", "Recorder", "RecorderError"]
ENCODINGS = ("protobuf", "json")  # [recorder] encoding
# A message's log time is its own time (publish time) when it reached the recorder within this of it
# (nearly always: the drivers stamp and publish in the same breath), else the recorder's clock. Two
# different jittering nanosecond stamps per message were 8 of a recording's 120 MB per field hour, for
# a difference of microseconds that says nothing; a message published late keeps its true log time.
LOG_TIME_SNAP_NS = 1_000_000
# Every message's MCAP sequence is 0 ("not used", as the format allows): a global counter cost 7.5 MB per
# field hour (it breaks the zstd match over each record's header) and no reader uses it; the file's order
# is the bus's order, which is what replay relies on.
SEQUENCE = 0


def software_version() -> str:
    try:
        from importlib.metadata import version

        v = version("idrive")
    except Exception:
        v = "unknown"
    head = Path(__file__).resolve().parents[2] / ".git" / "HEAD"
    with contextlib.suppress(OSError):
        ref = head.read_text().strip()
        if ref.startswith("ref: "):
            ref = (head.parent / ref[5:]).read_text().strip()
        v += f"+g{ref[:10]}"
    return v


class Recorder(FoxgloveViews):
    """Record a bus to MCAP files. ``attach(bus)``, ``start()``, ..., ``close()``."""

    def __init__(self, path_for: Callable[[int, int], Path], clock: Clock, *,
                 config_json: str = "{}", mission_json: str | None = None,
                 queue_max: int = 200_000, flush_s: float = 1.0,
                 rotate_bytes: int | None = None, rotate_s: float | None = None,
                 min_free_bytes: int = 0, fsync: bool = False, chunk_size: int = 1024 * 1024,
                 geo_origin: Any = None,
                 on_fault: Callable[[FaultRecord], None] | None = None,
                 open_stream: Callable[[Path], IO[bytes]] | None = None,
                 extra_metadata: dict[str, str] | None = None, tf_hz: float = 10.0,
                 message_index: bool = False, backpressure: bool | None = None,
                 retry_s: float = 5.0, hold_bytes: int = 32_000_000, retention: Retention | None = None,
                 free_bytes_of: Callable[[Path], int] | None = None, batch_s: float = 0.05,
                 encoding: str = "protobuf", zstd_level: int = 3, slim_rate_hz: float | None = None,
                 slim_wait_s: float = SLIM_STOP_WAIT_S) -> None:
        if encoding not in ENCODINGS:
            raise ValueError(f"encoding: {encoding!r} is not one of {', '.join(ENCODINGS)}")
        self._path_for = path_for
        self.clock = clock
        # the message stamps' parts (a subclass, which may have its own now(), stamps through it)
        self._stamp = clock.stamp_parts() if type(clock) is Clock else (clock.now, 0.0, clock.wall_epoch)
        self.config_json = config_json
        self.mission_json = mission_json
        self.queue_max = queue_max
        self.flush_s = flush_s
        self.rotate_bytes = rotate_bytes
        self.rotate_s = rotate_s
        self.min_free_bytes = min_free_bytes
        self.fsync = fsync
        self.chunk_size = chunk_size
        self.geo_origin = geo.origin_of(geo_origin)
        self.on_fault = on_fault
        self._open_stream: Callable[[Path], IO[bytes]] = open_stream or Sink  # type: ignore[assignment]
        self._free_bytes = free_bytes_of or free_bytes
        self.retry_s = retry_s
        self.batch_s = batch_s  # the writer thread rests this long after draining the queue (batches)
        self.hold_bytes = hold_bytes
        self.retention = retention
        self.extra_metadata = extra_metadata or {}
        # Message indexes are 16 uncompressed bytes per message (a third of a file at full rates), off
        # by default: readers (make_reader, idrive log) find messages through the chunk indexes, which
        # stay, and decompress each chunk they need whole anyway.
        self.index_types = IndexType.ALL if message_index else IndexType.ALL & ~IndexType.MESSAGE
        # A full queue drops (real time: the control loop never waits for the disk), except on virtual
        # time (None: decided at start), where the simulation waits for the writer instead.
        self.backpressure = backpressure
        self.version = software_version()
        self._q: queue.SimpleQueue[Any] = queue.SimpleQueue()
        self._codecs: dict[type, TypeCodec | ProtoCodec] = {}
        self.encoding = encoding
        self.zstd_level = zstd_level
        self.binary = encoding == "protobuf"
        self.enqueued = 0
        self.dropped = 0
        self.accepting = False
        self.failed: str | None = None
        self.down: str | None = None  # why it cannot write now (it retries); None: it writes
        self.state = "idle"  # idle | recording | down | stopped
        self.states: list[RecorderState] = []  # every change, in order (also on /recorder/state)
        self.files: list[Path] = []
        # [recorder] slim: each closed file's slim copy beside it, written by a child process (slimjob)
        self.slims: SlimJobs | None = SlimJobs(slim_rate_hz) if slim_rate_hz else None
        self.slim_wait_s = slim_wait_s
        self._bus: Any = None
        self._entry: Any = None
        self._loop: asyncio.AbstractEventLoop | None = None
        self._loop_thread: int | None = None
        self._thread: threading.Thread | None = None
        self._undo_logs: Callable[[], None] | None = None
        self._tf_period_ns = int(1e9 / tf_hz) - 1_000_000  # a transform for the 3D panel; /pose has them all
        self._last_tf_ns = -(2**62)
        self._current: Path | None = None
        self._writer: _FileWriter | None = None

    # ---- constructors ------------------------------------------------------------------------
    @classmethod
    def for_run(cls, path: str | Path, *, clock: Clock, cfg: Any = None, mission: Any = None,
                **kw: Any) -> Recorder:
        """One run to one file (``idrive simulate --log``); with rotation, ``name-001.mcap``..."""
        p = Path(path)

        def path_for(index: int, unix_ns: int) -> Path:
            return p if index == 0 else p.with_name(f"{p.stem}-{index:03d}{p.suffix}")

        kw.setdefault("geo_origin", geo_origin_of(cfg))
        _encoding_from(recorder_config(cfg), kw)
        kw.setdefault("slim_wait_s", 600.0)  # a simulation's one file: its copy is part of the run
        return cls(path_for, clock, config_json=_dump_json(cfg),
                   mission_json=_dump_json(mission) if mission is not None else None, **kw)

    @classmethod
    def for_daemon(cls, log_dir: str | Path, clock: Clock, cfg: Any = None, *, mission: Any = None,
                   recorder: RecorderConfig | None = None, rotate_mb: float | None = None,
                   rotate_s: float | None = None, min_free_mb: float | None = None, fsync: bool | None = None,
                   **kw: Any) -> Recorder:
        """The daemon's recording: ``log_dir/idrive-YYYYmmdd-HHMMSS-NNN.mcap``, rotated by size and
        age, down (a fault; it retries) while the disk has less than ``min_free_mb`` free, old files
        deleted by the retention policy. Settings from ``recorder`` (default: the config's
        ``[recorder]``, ``idrive.recording.config``); the keyword arguments win over both."""
        rc = recorder or recorder_config(cfg)
        d = Path(log_dir)
        d.mkdir(parents=True, exist_ok=True)

        def path_for(index: int, unix_ns: int) -> Path:
            stamp = time.strftime("%Y%m%d-%H%M%S", time.gmtime(unix_ns / 1e9))
            return d / f"idrive-{stamp}-{index:03d}.mcap"

        _encoding_from(rc, kw)
        kw.setdefault("slim_wait_s", SLIM_STOP_WAIT_S)
        # The writer thread's every wake-up costs the tablet as much as a small callback: on real time it
        # takes a quarter second's messages at once (about 180 at full rates; the chunk closes each second).
        kw.setdefault("batch_s", DAEMON_BATCH_S)
        kw.setdefault("retry_s", rc.retry_s)
        kw.setdefault("hold_bytes", int(rc.hold_mb * 1e6))
        kw.setdefault("retention", Retention(d, int(rc.keep_gb * 1e9), rc.keep_days * 86400.0))
        kw.setdefault("geo_origin", geo_origin_of(cfg))
        rec = cls(path_for, clock, config_json=_dump_json(cfg),
                  mission_json=_dump_json(mission) if mission is not None else None,
                  rotate_bytes=int((rc.rotate_mb if rotate_mb is None else rotate_mb) * 1e6),
                  rotate_s=rc.rotate_s if rotate_s is None else rotate_s,
                  min_free_bytes=int((rc.min_free_mb if min_free_mb is None else min_free_mb) * 1e6),
                  fsync=rc.fsync if fsync is None else fsync, **kw)
        if rec.slims is not None:
            rec.slims.catch_up(d)  # started by the writer thread, after the file it opens
        return rec

    # ---- the control-loop side ----------------------------------------------------------------
    def attach(self, bus: Any, machine: Any = None, logs: bool = True,
               log_publish: Callable[[str, Any], None] | None = None) -> None:
        """Listen to every topic. Attach before the supervisor starts, so that each message is
        recorded before what it causes (replay relies on the file's order being the bus's).

        ``machine`` (the supervisor's ``fsm``) gets its inputs published on ``/fsm/input`` for
        ``idrive log replay``; ``logs`` publishes structlog events on ``/log``: those of this thread
        only, unless ``log_publish`` is a publisher that may be called from any thread (the daemon's
        ``ControlPort.publish``).
        """
        from idrive.recording.tap import install_log_tap, tap_machine

        self._bus = bus
        self._entry = bus.listen(self._on_message)
        if machine is not None:
            tap_machine(machine, bus.publish)
        if logs:
            self._undo_logs = install_log_tap(log_publish or bus.publish, self.clock.now,
                                              any_thread=log_publish is not None)

    def start(self) -> None:
        with contextlib.suppress(RuntimeError):
            self._loop = asyncio.get_running_loop()
        self._loop_thread = threading.get_ident()
        from idrive.vtime import VirtualTimeLoop

        if self.backpressure is None:
            self.backpressure = isinstance(self._loop, VirtualTimeLoop)
        self.accepting = True
        self._thread = threading.Thread(target=self._run, name="mcap-writer", daemon=True)
        self._thread.start()

    def rebind(self) -> None:
        """The bus moved to this thread's running loop (the daemon's control thread): report faults there."""
        self._loop = asyncio.get_running_loop()
        self._loop_thread = threading.get_ident()

    def set_mission(self, mission: Any) -> None:
        """A new mission: attached to the current file now and to every later one."""
        self.mission_json = mission if isinstance(mission, str) else _dump_json(mission)
        if self.accepting:
            self._q.put(("__attach__", "mission.json", self.mission_json.encode(), self._now_ns()))

    def _now_ns(self) -> int:
        return self.clock.to_unix_ns(self.clock.now())

    def _on_message(self, topic: str, msg: Any) -> None:
        if not self.accepting:
            return
        if self._q.qsize() >= (VIRTUAL_QUEUE_MAX if self.backpressure else self.queue_max) and not (
                self.backpressure and self._wait_for_writer()):
            self.dropped += 1
            return
        loop_time, start, epoch = self._stamp
        now_ns = int((epoch + (loop_time() - start)) * 1e9)  # clock.to_unix_ns(clock.now()), inlined
        t = getattr(msg, "t", None)
        pub_ns = int((epoch + t) * 1e9) if isinstance(t, float | int) else now_ns
        if -LOG_TIME_SNAP_NS < now_ns - pub_ns < LOG_TIME_SNAP_NS:
            now_ns = pub_ns  # see LOG_TIME_SNAP_NS
        seq = SEQUENCE
        cls = type(msg)
        if topic == TOPIC_POSE and cls is PoseRecord:
            self._pose(msg, now_ns, pub_ns, seq)
            return
        if topic == TOPIC_LOG and cls is LogRecord:
            self._log(msg, now_ns, pub_ns, seq)
            return
        codec = self._codecs.get(cls)
        if codec is None:
            codec = self._codecs[cls] = self._codec_for(cls, topic)
        try:
            data = codec.dump(msg)
        except Exception as exc:  # an odd message must not break the publisher: record why instead
            codec, data = self._json_of(msg, exc)
        self._q.put((topic, codec, data, now_ns, pub_ns, seq))
        self.enqueued += 1
        if cls is PrismFix and self.geo_origin is not None and msg.valid:
            self._location(msg, now_ns, pub_ns, seq)
        elif cls is MissionRecord:
            self._mission(msg, now_ns, pub_ns, seq)

    def _codec_for(self, cls: type, topic: str) -> TypeCodec | ProtoCodec:
        """protobuf where the type has a protobuf form (``pbcodec``: every type the daemon publishes has
        one), unless JSON is asked for."""
        if self.binary:
            pc = proto_codec_for(cls)
            if pc is not None:
                return pc
        return codec_for(cls)

    @staticmethod
    def _json_of(msg: Any, exc: Exception) -> tuple[TypeCodec, bytes]:
        """A message its codec could not take, in JSON (its own channel if the topic's is protobuf)."""
        codec = codec_for(type(msg))
        try:
            return codec, codec.dump(msg)
        except Exception as exc2:
            return codec, json.dumps({"unserializable": repr(msg)[:500], "error": repr(exc2)}).encode()

    def _wait_for_writer(self) -> bool:
        """On virtual time: hold the simulated control loop until the writer has caught up (half the
        queue). Time stands still meanwhile, so nothing is late; a simulation that outruns its
        recorder (it does: the loop thread never waits on I/O and starves the writer of the GIL)
        would otherwise drop messages, or queue the whole run in memory. False: no writer to wait for."""
        t = self._thread
        while self._q.qsize() >= VIRTUAL_QUEUE_MAX // 2:
            if not self.accepting or t is None or not t.is_alive():
                return False
            time.sleep(0.0005)
        return True

    def alive(self) -> bool:
        """Health: the writer thread runs (records, or retries while ``down``). False before
        ``start()``, after ``close()``, and once the thread died (``failed`` says why)."""
        t = self._thread
        return t is not None and t.is_alive() and self.failed is None

    @property
    def faults(self) -> int:
        """Outages since the start (each: a write failed, or free space fell under the floor)."""
        return getattr(self._writer, "faults", 0)

    @property
    def recording(self) -> bool:
        """Alive and writing: not down."""
        return self.alive() and self.down is None

    @property
    def current_file(self) -> Path | None:
        """The file being written, or None between files (before the first message, after a close)."""
        return self._current

    def rotate(self, timeout: float = 30.0) -> Path:
        """Finish the file being written and open the next; return the path of the one closed.

        Thread-safe, and blocking until the writer thread has done it (a few ms: the last chunk,
        the summary and the indexes), so call it off the event loop (``asyncio.to_thread``). Every
        message published before the call is in the closed file, every later one in the next.
        Raises ``RecorderError`` if the recorder is not recording or has nothing to close yet.
        """
        if not self.accepting or self._thread is None:
            raise RecorderError(f"not recording: {self.failed}" if self.failed else "not recording")
        req = _RotateRequest()
        self._q.put(req)
        deadline = time.monotonic() + timeout
        while not req.done.wait(0.05):
            if self._thread is None or not self._thread.is_alive() or time.monotonic() > deadline:
                raise RecorderError(f"the writer thread did not rotate: {self.failed or 'no answer'}")
        if req.error is not None or req.closed is None:
            raise RecorderError(req.error or "nothing to close")
        return req.closed

    def close(self, timeout: float = 30.0) -> None:
        """Write what is queued, finish the file (summary, indexes) and stop the thread."""
        self.accepting = False
        if self._undo_logs is not None:
            self._undo_logs()
            self._undo_logs = None
        if self._bus is not None and self._entry is not None:
            with contextlib.suppress(ValueError):
                self._bus.unlisten(self._entry)
            self._entry = None
        if self._thread is not None:
            self._q.put(_STOP)
            self._thread.join(timeout)
            self._thread = None
        if self.slims is not None:  # the last file's copy: under systemd, what outlives the daemon is killed
            self.slims.wait(self.slim_wait_s)

    # ---- the writer thread -------------------------------------------------------------------------
    def _run(self) -> None:
        w = self._writer = _FileWriter(self)
        try:
            w.run()
        except BaseException as exc:  # the recorder may die; the daemon must not
            self._fail(f"recorder stopped: {type(exc).__name__}: {exc}")
        finally:
            w.abandon()

    def _fail(self, reason: str) -> None:
        """Stop recording for good (the writer thread died) and tell the daemon, from whichever
        thread noticed: ``/recorder/state`` stopped, a ``FaultRecord`` on ``/fault``, ``on_fault``."""
        if self.failed is not None:
            return
        self.failed = reason
        self.accepting = False
        rec = FaultRecord(self.clock.now(), "recorder", reason, "stopped")
        self._state("stopped", reason, self._current, 0)

        def report() -> None:
            log.error("recording_stopped", reason=reason)
            if self._bus is not None:
                self._bus.publish(TOPIC_FAULT, rec)
            if self.on_fault is not None:
                self.on_fault(rec)

        self._on_loop(report)

    def _state(self, state: str, reason: str, path: Path | None, held: int) -> None:
        """A change of state, from the writer thread: kept, and published on ``/recorder/state``
        (on the loop's thread: the bus is not thread-safe) for the supervisor and the record."""
        self.state = state
        self.down = (reason or state) if state == "down" else None
        msg = RecorderState(self.clock.now(), state, reason, str(path) if path is not None else "",
                            self.faults, held, self.dropped)
        self.states.append(msg)

        def publish() -> None:
            if self._bus is not None:
                self._bus.publish(TOPIC_RECORDER, msg)

        self._on_loop(publish)

    def _on_loop(self, fn: Callable[[], None]) -> None:
        loop = self._loop
        if loop is not None and threading.get_ident() != self._loop_thread and loop.is_running():
            with contextlib.suppress(RuntimeError):
                loop.call_soon_threadsafe(fn)
                return
        fn()


def _encoding_from(rc: RecorderConfig, kw: dict[str, Any]) -> None:
    """``[recorder]``'s encoding, chunk period and zstd level, unless the caller gave its own."""
    kw.setdefault("encoding", rc.encoding)
    kw.setdefault("flush_s", rc.chunk_s)
    kw.setdefault("zstd_level", rc.zstd_level)
    if rc.slim:
        kw.setdefault("slim_rate_hz", rc.slim_rate_hz)


def geo_origin_of(cfg: Any) -> geo.Origin | None:
    """The config's ``[field] geo_origin`` (None: a bare local grid, or a config without one)."""
    return geo.origin_of(getattr(getattr(cfg, "field", None), "geo_origin", None))


def _dump_json(obj: Any) -> str:
    if obj is None:
        return "null"
    if hasattr(obj, "model_dump_json"):
        return str(obj.model_dump_json())
    return json.dumps(obj, default=str)
