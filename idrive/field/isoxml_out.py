"""The robot's task back to the farm as ISO 11783-10 TaskData: ``TASKDATA.XML`` and its time log.

Written with the ``isoxml`` package's schema classes (xsdata bindings of the ISO 11783-10 v4 XSD), so
every element and attribute name, enumeration and identifier pattern is the schema's, not a string
typed here. What is written:

- a partfield (``PFD``) with the field's rows as AB guidance lines (``GGP``/``GPN`` type 1, ``LSG``
  type 5 with ``PNT`` A and B): what the farm software already knows, so it can match the task to it;
- the robot as a device (``DVC``, one element) with the process data it logs: Actual Work State
  (DDI 141: the tool down), Total Electrical Energy (DDI 573, Wh) and Effective Total Time (DDI 119, s);
- one task (``TSK``, completed) with one effective time (``TIM`` type 4) per worked span, carrying its
  time and energy, and the time log (``TLG00001``): its header ``TLG00001.XML`` (a ``TIM`` template
  with a ``PTN`` and the ``DLV`` columns) and the binary ``TLG00001.BIN``, one record per prism epoch
  along the rows: time, position, work state and the energy so far.

The binary layout is ISO 11783-10's (little-endian): milliseconds since midnight (uint32) and days
since 1980-01-01 (uint16), north and east in 1e-7 degrees (int32), the position status (uint8), the
count of values (uint8) and each value as its column index (uint8) and int32.
"""

from __future__ import annotations

import datetime as dt
import struct
import xml.etree.ElementTree as ET
from dataclasses import dataclass
from decimal import Decimal
from pathlib import Path
from typing import Any

DDI_WORK_STATE = 141
DDI_ENERGY_WH = 573  # Total Electrical Energy, 0.001 kWh per unit
DDI_EFFECTIVE_TIME_S = 119
EPOCH_1980 = dt.datetime(1980, 1, 1, tzinfo=dt.UTC)


@dataclass(frozen=True)
class TaskRow:
    row: int
    a: tuple[float, float]  # (lat, lon) where the row starts
    b: tuple[float, float]


@dataclass(frozen=True)
class TaskSpan:
    row: int
    start_unix: float
    end_unix: float
    energy_wh: float


@dataclass(frozen=True)
class LogRecord:
    t_unix: float
    lat: float
    lon: float
    working: bool
    energy_wh: float  # since the task began


def _time(t: float) -> dt.datetime:
    return dt.datetime.fromtimestamp(t, tz=dt.UTC).replace(microsecond=int(t % 1 * 1000) * 1000)


def _binary(records: list[LogRecord]) -> bytes:
    out = bytearray()
    for r in records:
        when = _time(r.t_unix)
        midnight = when.replace(hour=0, minute=0, second=0, microsecond=0)
        ms = int((when - midnight).total_seconds() * 1000)
        days = (midnight - EPOCH_1980).days
        out += struct.pack("<IHiiB", ms, days, round(r.lat * 1e7), round(r.lon * 1e7), 4)  # 4: RTK fixed-grade
        out += struct.pack("<BBiBi", 2, 0, int(r.working), 1, round(r.energy_wh))
    return bytes(out)


def _header() -> str:
    tim = ET.Element("TIM", {"A": "", "D": "4"})
    ET.SubElement(tim, "PTN", {"A": "", "B": "", "D": ""})
    ET.SubElement(tim, "DLV", {"A": f"{DDI_WORK_STATE:04X}", "B": "", "C": "DET-1"})
    ET.SubElement(tim, "DLV", {"A": f"{DDI_ENERGY_WH:04X}", "B": "", "C": "DET-1"})
    return '<?xml version="1.0" encoding="UTF-8"?>\n' + ET.tostring(tim, encoding="unicode") + "\n"


def write_taskdata(out_dir: str | Path, name: str, rows: list[TaskRow], spans: list[TaskSpan],
                   records: list[LogRecord], software_version: str = "0") -> list[Path]:
    """``TASKDATA.XML``, ``TLG00001.XML`` and ``TLG00001.BIN`` into ``out_dir`` (created); the paths."""
    import isoxml.models.base.v4 as iso
    from isoxml.util.isoxml_io import isoxml_to_text

    d = Path(out_dir)
    d.mkdir(parents=True, exist_ok=True)
    patterns = [iso.GuidancePattern(
        id=f"GPN{r.row + 1}", designator=f"row {r.row}", type=iso.GuidancePatternType.AB,
        line_strings=[iso.LineString(type=iso.LineStringType.GuidancePattern, points=[
            iso.Point(type=iso.PointType.GuidanceReferenceA, north=_dec(r.a[0]), east=_dec(r.a[1])),
            iso.Point(type=iso.PointType.GuidanceReferenceB, north=_dec(r.b[0]), east=_dec(r.b[1]))])])
        for r in rows]
    pfd = iso.Partfield(id="PFD1", designator=name[:32] or "field", area=0,
                        guidance_groups=[iso.GuidanceGroup(id="GGP1", designator="rows", guidance_patterns=patterns)])
    device = iso.Device(
        id="DVC-1", designator="idrive robot", software_version=software_version[:32],
        client_name=bytes.fromhex("A00086000D300841"), structure_label="69647269766531",
        localization_label="FF000000006564",
        elements=[iso.DeviceElement(id="DET-1", object_id=1, type=iso.DeviceElementType.Device,
                                    designator="robot", number=0, parent_object_id=0,
                                    device_object_references=[iso.DeviceObjectReference(device_object_id=k)
                                                              for k in (2, 3, 4)])],
        process_data=[iso.DeviceProcessData(object_id=k, ddi=bytes.fromhex(f"{ddi:04X}"), property=1,
                                            trigger_methods=31, designator=label)
                      for k, ddi, label in ((2, DDI_WORK_STATE, "work state"), (3, DDI_ENERGY_WH, "energy"),
                                            (4, DDI_EFFECTIVE_TIME_S, "effective time"))])
    def dlv(ddi: int, value: float) -> Any:
        return iso.DataLogValue(process_data_ddi=bytes.fromhex(f"{ddi:04X}"), process_data_value=round(value),
                                device_element_id_ref="DET-1")

    times = [iso.Time(start=_xml_time(s.start_unix), stop=_xml_time(s.end_unix),
                      duration=round(s.end_unix - s.start_unix), type=iso.TimeType.Effective,
                      data_log_values=[dlv(DDI_ENERGY_WH, s.energy_wh),
                                       dlv(DDI_EFFECTIVE_TIME_S, s.end_unix - s.start_unix)])
             for s in spans]
    task = iso.Task(id="TSK1", designator=name[:32] or "field", partfield_id_ref="PFD1",
                    status=iso.TaskStatus.Completed, times=times,
                    time_logs=[iso.TimeLog(filename="TLG00001", type=iso.TimeLogType.BinaryTimelogFileType1)])
    task_data = iso.Iso11783TaskData(
        management_software_manufacturer="idrive", management_software_version=software_version[:32],
        task_controller_manufacturer="idrive", task_controller_version=software_version[:32],
        data_transfer_origin=iso.Iso11783TaskDataDataTransferOrigin.MICS,
        partfields=[pfd], devices=[device], tasks=[task])
    paths = [d / "TASKDATA.XML", d / "TLG00001.XML", d / "TLG00001.BIN"]
    paths[0].write_text(isoxml_to_text(task_data), encoding="utf-8")
    paths[1].write_text(_header(), encoding="utf-8")
    paths[2].write_bytes(_binary(records))
    return paths


def _dec(v: float) -> Decimal:
    return Decimal(f"{v:.9f}")


def _xml_time(t: float) -> Any:
    from xsdata.models.datatype import XmlDateTime

    return XmlDateTime.from_datetime(_time(t))
