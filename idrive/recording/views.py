"""What the recorder writes besides the bus's own messages: Foxglove's views of the pose, the prism and the field.

- ``/pose`` (foxglove.PoseInFrame) for every valid ``PoseRecord``, ``/tf`` (foxglove.FrameTransform)
  after it at ``tf_hz`` at most; an invalid pose goes to ``/pose/invalid`` as the record itself;
- with ``[field] geo_origin``: ``/<device>/location`` (foxglove.LocationFix) for each valid prism fix,
  and ``/field/rows`` (foxglove.GeoJSON), the mission's rows, latched (every later file opens with them);
- ``/log`` (foxglove.Log) for each ``LogRecord``, the journal.

In the recorder's encoding (``binary``: ``foxproto``; JSON: ``foxjson`` and the pydantic models of
``idrive.recording.foxglove``). A mixin of ``Recorder``: it runs on the control loop, in the listener.
"""

from __future__ import annotations

import queue
from typing import Any

from hal.messages import PrismFix
from idrive.control.mission import Mission
from idrive.control.records import TOPIC_LOG, TOPIC_POSE, LogRecord, MissionRecord, PoseRecord
from idrive.recording import foxglove, foxjson, foxproto, geo
from idrive.recording.codec import TypeCodec
from idrive.recording.foxproto import FoxProto
from idrive.recording.pbcodec import ProtoCodec

TOPIC_TF = "/tf"
TOPIC_POSE_INVALID = "/pose/invalid"
TOPIC_FIELD_ROWS = "/field/rows"


class FoxgloveViews:
    """The recorder's Foxglove messages (see the module); what it needs of the ``Recorder`` is declared here."""

    binary: bool
    geo_origin: geo.Origin | None
    mission_json: str | None
    enqueued: int
    _q: queue.SimpleQueue[Any]
    _codecs: dict[type, TypeCodec | ProtoCodec]
    _tf_period_ns: int
    _last_tf_ns: int

    def set_mission(self, mission: Any) -> None:
        raise NotImplementedError  # Recorder's

    def _codec_for(self, cls: type, topic: str) -> TypeCodec | ProtoCodec:
        raise NotImplementedError  # Recorder's

    # ---- the map (geo_origin) --------------------------------------------------------------------
    def _location(self, fix: PrismFix, now_ns: int, pub_ns: int, seq: int) -> None:
        """Each prism fix again as ``/<device>/location`` (foxglove.LocationFix), for the Map panel."""
        assert self.geo_origin is not None
        topic = f"/{fix.device}/location"
        if self.binary:
            lat, lon, alt = geo.grid_to_geodetic(fix.x_m, fix.y_m, fix.z_m, self.geo_origin)
            data = foxproto.location_fix(pub_ns, lat, lon, alt, fix.sigma_m * fix.sigma_m, "prism")
            self._put(topic, foxproto.LOCATION_PB, data, now_ns, pub_ns, seq)
            return
        loc = foxglove.location_fix(fix.x_m, fix.y_m, fix.z_m, fix.sigma_m, self.geo_origin, pub_ns)
        self._put(topic, "foxglove.LocationFix", loc.model_dump_json().encode(), now_ns, pub_ns, seq)

    def _mission(self, rec: MissionRecord, now_ns: int, pub_ns: int, seq: int) -> None:
        """A mission started: attach it (the daemon's files get it here), and with a geo-referenced grid
        put its rows on ``/field/rows`` (foxglove.GeoJSON), latched: every later file opens with them."""
        if rec.mission_json != self.mission_json:
            self.set_mission(rec.mission_json)
        if self.geo_origin is None:
            return
        try:
            rows = geo.field_geojson(Mission.model_validate_json(rec.mission_json), self.geo_origin)
        except ValueError:
            return  # not a mission this version can read: the attachment still has it
        if rows is not None:
            schema: str | FoxProto
            if self.binary:
                schema, data = foxproto.GEOJSON_PB, foxproto.geojson(rows)
            else:
                schema, data = "foxglove.GeoJSON", foxglove.GeoJSON(geojson=rows).model_dump_json().encode()
            self._q.put((TOPIC_FIELD_ROWS, schema, data, now_ns, pub_ns, seq, "latched"))
            self.enqueued += 1

    def _log(self, rec: LogRecord, now_ns: int, pub_ns: int, seq: int) -> None:
        """A journal event as foxglove.Log (Foxglove's Log panel), at the time it was logged."""
        if self.binary:
            self._put(TOPIC_LOG, foxproto.LOG_PB, foxproto.log(pub_ns, *foxglove.log_fields(rec)), now_ns, pub_ns,
                      seq)
            return
        self._put(TOPIC_LOG, "foxglove.Log", foxglove.log_message(rec, pub_ns).model_dump_json().encode(), now_ns,
                  pub_ns, seq)

    def _put(self, topic: str, schema: str | FoxProto, data: bytes, now_ns: int, pub_ns: int, seq: int) -> None:
        self._q.put((topic, schema, data, now_ns, pub_ns, seq))
        self.enqueued += 1

    def _pose(self, p: PoseRecord, now_ns: int, pub_ns: int, seq: int) -> None:
        if not p.valid:
            codec = self._codecs.get(PoseRecord) or self._codec_for(PoseRecord, TOPIC_POSE_INVALID)
            self._q.put((TOPIC_POSE_INVALID, codec, codec.dump(p), now_ns, pub_ns, seq))
            self.enqueued += 1
            return
        v = foxjson.pose_values(p)
        if self.binary:  # NaN is a double like any other here
            self._put(TOPIC_POSE, foxproto.POSE_PB, foxproto.pose_in_frame(pub_ns, v), now_ns, pub_ns, seq)
            if self._tf_due(pub_ns):
                self._put(TOPIC_TF, foxproto.TF_PB, foxproto.frame_transform(pub_ns, v), now_ns, pub_ns, seq)
            return
        total = sum(v)
        if total - total != 0:  # a NaN or an infinity: the models write those as null
            self._pose_models(p, now_ns, pub_ns, seq)
            return
        self._put(TOPIC_POSE, "foxglove.PoseInFrame", foxjson.pose_in_frame_json(pub_ns, v), now_ns, pub_ns, seq)
        if self._tf_due(pub_ns):
            self._put(TOPIC_TF, "foxglove.FrameTransform", foxjson.frame_transform_json(pub_ns, v), now_ns, pub_ns,
                      seq)

    def _tf_due(self, pub_ns: int) -> bool:
        """``/tf`` follows ``/pose`` at ``tf_hz`` at most (the 3D panel needs no more); True: write one now."""
        if pub_ns - self._last_tf_ns < self._tf_period_ns:
            return False
        self._last_tf_ns = pub_ns
        return True

    def _pose_models(self, p: PoseRecord, now_ns: int, pub_ns: int, seq: int) -> None:
        pose = foxglove.pose_in_frame(p, pub_ns)
        self._put(TOPIC_POSE, "foxglove.PoseInFrame", pose.model_dump_json().encode(), now_ns, pub_ns, seq)
        if not self._tf_due(pub_ns):
            return
        tf = foxglove.FrameTransform(timestamp=pose.timestamp, parent_frame_id=foxglove.WORLD_FRAME,
                                     child_frame_id=foxglove.ROBOT_FRAME, translation=pose.pose.position,
                                     rotation=pose.pose.orientation)
        self._put(TOPIC_TF, "foxglove.FrameTransform", tf.model_dump_json().encode(), now_ns, pub_ns, seq)
