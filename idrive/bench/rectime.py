"""Timing the recorder on a list of bus messages, and the bare ``mcap`` writer it is compared with
(``bare_write``: the same messages with the same encoders, on one thread): the one measurement both
recorder benchmarks (``idrive.bench.recorder``, ``idrive.bench.lean``) make. Imports nothing else of
``idrive.bench``, so either may use it."""

from __future__ import annotations

import asyncio
import os
import time
from pathlib import Path
from typing import Any

from hal.clock import Clock
from idrive.bus import Bus
from idrive.recording.recorder import Recorder


def time_recorder(msgs: list[tuple[str, Any]], path: Path, encoding: str = "protobuf") -> tuple[float, float, int]:
    """Publish ``msgs`` on a bus with the recorder attached: (publish s, until closed s, dropped).
    The baseline each recorder figure is compared with is a bare writer on the same messages."""

    async def record() -> tuple[float, float, int]:
        bus = Bus()
        rec = Recorder.for_run(path, clock=Clock(wall_epoch=1.75e9), queue_max=len(msgs) + 10,
                                  encoding=encoding)
        rec.attach(bus, logs=False)
        rec.start()
        t0 = time.perf_counter()
        for topic, m in msgs:
            bus.publish(topic, m)
        publish = time.perf_counter() - t0
        rec.close()
        return publish, time.perf_counter() - t0, rec.dropped

    return asyncio.run(record())


def bare_write(w: Any, msgs: list[tuple[str, Any]], encoding: str) -> None:
    """The baseline's loop: each message with the recorder's encoders, straight to ``w`` (no queue, no thread)."""
    from mcap.well_known import MessageEncoding, SchemaEncoding

    from idrive.control.records import PoseRecord
    from idrive.recording import foxglove, foxjson, foxproto
    from idrive.recording.codec import codec_for
    from idrive.recording.pbcodec import ProtoCodec, proto_codec_for

    binary = encoding == "protobuf"
    channels: dict[str, int] = {}
    codecs: dict[type, Any] = {}
    last_tf = -(2**62)
    for topic, m in msgs:
        ns = int((1.75e9 + m.t) * 1e9)
        items: list[tuple[str, Any, bytes]]
        if topic == "/pose" and type(m) is PoseRecord:
            v = foxjson.pose_values(m)
            tf_due = ns - last_tf >= 99_000_000
            if binary:
                items = [("/pose", foxproto.POSE_PB, foxproto.pose_in_frame(ns, v))]
                if tf_due:
                    items.append(("/tf", foxproto.TF_PB, foxproto.frame_transform(ns, v)))
            else:
                items = [("/pose", "foxglove.PoseInFrame", foxjson.pose_in_frame_json(ns, v))]
                if tf_due:
                    items.append(("/tf", "foxglove.FrameTransform", foxjson.frame_transform_json(ns, v)))
            if tf_due:
                last_tf = ns
        else:
            codec = codecs.get(type(m))
            if codec is None:
                codec = codecs[type(m)] = (binary and proto_codec_for(type(m))) or codec_for(type(m))
            items = [(topic, codec, codec.dump(m))]
        for tp, schema, data in items:
            cid = channels.get(tp)
            if cid is None:
                if isinstance(schema, foxproto.FoxProto):
                    sid = w.register_schema(schema.name, SchemaEncoding.Protobuf, foxproto.schema_bytes(schema.name))
                    cid = w.register_channel(tp, MessageEncoding.Protobuf, sid)
                elif isinstance(schema, ProtoCodec):
                    sid = w.register_schema(schema.schema_name, SchemaEncoding.Protobuf, schema.schema)
                    cid = w.register_channel(tp, MessageEncoding.Protobuf, sid)
                elif isinstance(schema, str):
                    sid = w.register_schema(schema, SchemaEncoding.JSONSchema, foxglove.schema_bytes(schema))
                    cid = w.register_channel(tp, MessageEncoding.JSON, sid)
                else:
                    sid = w.register_schema(schema.schema_name, SchemaEncoding.JSONSchema, schema.schema)
                    cid = w.register_channel(tp, MessageEncoding.JSON, sid)
                channels[tp] = cid
            w.add_message(cid, ns, data, ns, 0)


def compare(msgs: list[tuple[str, Any]], folder: Path, encoding: str = "protobuf", message_index: bool = True,
            rounds: int = 5, one_core: bool = False) -> dict[str, Any]:
    """The recorder against the bare writer on ``msgs``, alternating ``rounds`` times and keeping each
    side's best: one pass each swung the ratio by a third between runs on a shared machine.
    ``message_index`` False writes the bare file as the recorder's is (chunk indexes only).

    ``one_core``: both on one CPU (this thread's affinity, which the writer thread inherits). With
    the publisher and the writer thread on two cores, each hand-over of the interpreter lock moves
    the work to the other core's cold cache, which this burst of 100k messages does thousands of
    times a second: the ratio then ranged 0.9-1.5 between runs of one code, 1.0-1.1 on one core."""
    from mcap.writer import CompressionType, IndexType, Writer

    if one_core:
        cpus = os.sched_getaffinity(0)
        os.sched_setaffinity(0, {min(cpus)})
        try:
            return compare(msgs, folder, encoding, message_index, rounds)
        finally:
            os.sched_setaffinity(0, cpus)

    index = IndexType.ALL if message_index else IndexType.ALL & ~IndexType.MESSAGE
    bare, total, publish, dropped = float("inf"), float("inf"), float("inf"), 0
    for _ in range(rounds):
        t0 = time.perf_counter()
        with open(folder / "bare.mcap", "wb") as f:
            w = Writer(f, compression=CompressionType.ZSTD, index_types=index)
            w.start()
            bare_write(w, msgs, encoding)
            w.finish()
        bare = min(bare, time.perf_counter() - t0)
        p, t, d = time_recorder(msgs, folder / "rec.mcap", encoding=encoding)
        publish, total, dropped = min(publish, p), min(total, t), max(dropped, d)
    # the two times as measured (a run of 2,000 messages is ~17 ms: rounded to the ms they would not give
    # back their own ratio); people get them rounded by the printer, ``--json`` every digit
    return {"bare_writer_s": bare, "recorder_s": total, "ratio": round(total / bare, 2),
            "publish_us_per_msg": round(publish / len(msgs) * 1e6, 2), "recorder_msg_per_s": round(len(msgs) / total),
            "dropped": dropped, "rounds": rounds}
