"""Sans-IO codec for the Roboteq SDC2130 ("NextGen") serial/USB ASCII protocol.

Bytes go in, typed events come out; nothing here touches a port, a clock or an event loop, so the same
code serves the real driver, the simulator and the tests (h11 style). Section references (§1.x) point at
``/work/shared/reference/protocols.md``.

Grammar (§1.2-1.3): commands are ASCII lines ``<prefix>NAME [args...]`` ended by CR; replies are ``+``
(accepted), ``-`` (rejected, resend) or ``NAME=v1:v2:...`` for queries. With echo on (the default) the
controller first sends back the command line itself.
"""

from __future__ import annotations

import re
from collections.abc import Mapping
from dataclasses import dataclass

CR = b"\r"
DEFAULT_MAX_LINE = 256
_NAME_RE = re.compile(r"[A-Za-z][A-Za-z0-9]*")
_REPLY_RE = re.compile(rb"[A-Za-z][A-Za-z0-9]*=-?[0-9]+(?::-?[0-9]+)*")
_TEXT_RE = re.compile(rb"([A-Za-z][A-Za-z0-9]*)=(.+)")
_NUMERICISH = frozenset(b"0123456789-: ")
_ECHO_PREFIXES = frozenset(b"!?^~#%/")  # every command class of §1.2 can come back as echo
# The prefix and delimiter of the telemetry stream the driver defines (``/"DH?","?"...``, §1.7): Roboteq's
# own ROS driver uses the same, so a controller set up by either speaks one form. A stream line is
# ``DH?v1?v2?...``: values only, in the order of the stream's queries (one value each: the driver
# asks every query for one channel or field).
STREAM_PREFIX = b"DH?"
STREAM_DELIMITER = b"?"


class RoboteqError(ValueError):
    """The only exception this module raises: bad encoder arguments or a reply fed to the wrong helper."""


# --------------------------------------------------------------------------------------------- events
@dataclass(frozen=True, slots=True)
class Ack:
    """``+``: a command or config write was accepted (queries never get one; the reply is the ack)."""


@dataclass(frozen=True, slots=True)
class Nak:
    """``-``: unrecognised or rejected; the manual says to assume the command was lost and resend."""


@dataclass(frozen=True, slots=True)
class PresenceAck:
    """ASCII ACK (0x06), the controller's answer to the QRY (0x05) presence probe (§1.2)."""


@dataclass(frozen=True, slots=True)
class Echo:
    """Our own command line reflected back while echo is on (``^ECHOF 0``, the factory default)."""

    command: str


@dataclass(frozen=True, slots=True)
class Reply:
    """A numeric query/config reply ``NAME=a:b:c``; one value per channel/field, any sign and width."""

    name: str
    values: tuple[int, ...]


@dataclass(frozen=True, slots=True)
class TextReply:
    """A ``NAME=<text>`` reply that is not a number list, e.g. ``?FID`` or ``?TRN``; kept, not rejected."""

    name: str
    text: str


@dataclass(frozen=True, slots=True)
class StreamLine:
    """One line of a telemetry stream (``DH?v1?v2...``): the values, in the order of the stream's queries."""

    values: tuple[int, ...]


@dataclass(frozen=True, slots=True)
class Rejected:
    """A line that fits no reply form; reported (not raised) so the caller can count garbage and go on."""

    reason: str
    raw: bytes


Event = Ack | Nak | PresenceAck | Echo | Reply | TextReply | StreamLine | Rejected
_ACK, _NAK, _PRESENCE = Ack(), Nak(), PresenceAck()


# -------------------------------------------------------------------------------------------- decoder
class Decoder:
    """Incremental line decoder: ``feed()`` any chunking of the byte stream, get the same events back.

    * CR ends a line; LF is tolerated as a terminator too (so CRLF works; empty lines are skipped).
    * ``_`` counts as CR in the protocol (§1.2), so an echoed ``!G 1 100_!G 2 100_`` splits into two
      lines. The doc states this for the controller's *input*; that echo reflects ``_`` literally is
      inferred. A caller that reads ``_`` inside text replies can pass ``underscore_terminates=False``.
    * Other bytes below 0x20 are ignored, as the controller does (§1.2), except 0x06 (presence ACK),
      which yields :class:`PresenceAck` and also ends the current line.
    * A line longer than ``max_line`` bytes is reported once as ``Rejected("line too long", first
      max_line bytes)``; the rest up to the next terminator is dropped, so the decoder resyncs per line.
    """

    def __init__(self, *, underscore_terminates: bool = True, max_line: int = DEFAULT_MAX_LINE) -> None:
        if max_line < 1:
            raise RoboteqError(f"max_line must be >= 1, got {max_line}")
        self.max_line = max_line
        src, dst = b"\n", b"\r"
        if underscore_terminates:
            src, dst = src + b"_", dst + b"\r"
        self._table = bytes.maketrans(src, dst)
        self._delete = bytes(c for c in range(0x20) if c not in (0x0A, 0x0D, 0x06))
        self._buf = bytearray()
        self._discarding = False

    def feed(self, data: bytes) -> list[Event]:
        """Consume ``data`` and return the events of every line it completes. Never raises."""
        data = bytes(data).translate(self._table, self._delete)
        out: list[Event] = []
        if b"\x06" in data:
            parts = data.split(b"\x06")
            for part in parts[:-1]:
                self._segment(part + CR, out)
                out.append(_PRESENCE)
            data = parts[-1]
        self._segment(data, out)
        return out

    def reset(self) -> None:
        """Drop any partial line, e.g. after reopening the port."""
        self._buf.clear()
        self._discarding = False

    def _segment(self, data: bytes, out: list[Event]) -> None:
        pieces = data.split(CR)
        tail = pieces.pop()
        if pieces:
            first = pieces[0]
            if self._discarding:
                self._discarding = False
                pieces = pieces[1:]  # the end of an over-long line: already reported
            elif self._buf:
                self._buf += first
                pieces[0] = bytes(self._buf)
            self._buf.clear()
            for line in pieces:
                if line:
                    out.append(self._line(line))
        if self._discarding:
            return
        self._buf += tail
        if len(self._buf) > self.max_line:
            out.append(Rejected("line too long", bytes(self._buf[: self.max_line])))
            self._buf.clear()
            self._discarding = True

    def _line(self, line: bytes) -> Event:
        if len(line) > self.max_line:
            return Rejected("line too long", line[: self.max_line])
        body = line.strip(b" ")
        if body == b"+":
            return _ACK
        if body == b"-":
            return _NAK
        if not body:
            return Rejected("blank line", line)
        if body.startswith(STREAM_PREFIX):
            return _stream_line(body)
        try:
            text = body.decode("ascii")
        except UnicodeDecodeError:
            return Rejected("non-ascii", line)
        if body[0] in _ECHO_PREFIXES:
            return Echo(text)
        if _REPLY_RE.fullmatch(body):
            name, _, rest = text.partition("=")
            try:
                return Reply(name.upper(), tuple(int(v) for v in rest.split(":")))
            except ValueError:  # only if max_line was raised past Python's int-digits limit
                return Rejected("number too long", line)
        m = _TEXT_RE.fullmatch(body)
        if m is None:
            return Rejected("unrecognised line", line)
        if _NUMERICISH.issuperset(m.group(2)):
            return Rejected("malformed values", line)
        return TextReply(m.group(1).decode("ascii").upper(), m.group(2).decode("ascii"))


def _stream_line(body: bytes) -> Event:
    """The fast path: one split and C-level int parsing, no per-field objects."""
    parts = body[len(STREAM_PREFIX):].split(STREAM_DELIMITER)
    try:
        return StreamLine(tuple(map(int, parts)))
    except ValueError:
        return Rejected("malformed stream values", body)


# ------------------------------------------------------------------------------------------- encoders
def _name(name: str) -> str:
    if not isinstance(name, str) or not _NAME_RE.fullmatch(name):
        raise RoboteqError(f"invalid command name {name!r}")
    return name.upper()


def _int(value: object, what: str, lo: int | None = None, hi: int | None = None) -> int:
    if isinstance(value, bool) or not isinstance(value, int):
        raise RoboteqError(f"{what} must be an int, got {value!r}")
    if (lo is not None and value < lo) or (hi is not None and value > hi):
        raise RoboteqError(f"{what} {value} outside {lo}..{hi}")
    return value


def _line_of(prefix: str, name: str, args: tuple[object, ...]) -> bytes:
    tokens = [prefix + _name(name), *(str(_int(a, "argument")) for a in args)]
    return " ".join(tokens).encode("ascii") + CR


def encode_command(name: str, *args: int) -> bytes:
    """Runtime command ``!NAME a b``; the only traffic that refreshes the ``^RWD`` watchdog (§1.6)."""
    return _line_of("!", name, args)


def encode_query(name: str, channel: int | None = None) -> bytes:
    """Runtime query ``?NAME [channel]``; without a channel the controller returns every channel."""
    args = () if channel is None else (_int(channel, "channel", 1),)
    return _line_of("?", name, args)


def encode_config_set(name: str, *args: int) -> bytes:
    """Configuration write ``^NAME [ch] value``, answered ``+``."""
    if not args:
        raise RoboteqError("a configuration write needs a value")
    return _line_of("^", name, args)


def encode_config_read(name: str, channel: int | None = None) -> bytes:
    """Configuration read ``~NAME [ch]``. Reply presumably ``NAME=value`` (UNCONFIRMED, §1.8)."""
    args = () if channel is None else (_int(channel, "channel", 1),)
    return _line_of("~", name, args)


def encode_history(arg: str | int | None = None) -> bytes:
    """Query-history control (§1.7), the cheap way to stream telemetry without re-sending queries.

    ``None`` -> ``#``: run the next buffered query once, stop automatic sending. ``"C"`` -> ``# C``:
    clear the 16-entry buffer (no reply). ``nn`` -> ``# nn``: one buffered query per nn ms (1..32000),
    cycling, so k queries each repeat every k*nn ms. Whether the triggering query is echoed is
    UNCONFIRMED; the decoder copes either way (an echo is just an :class:`Echo` event).
    """
    if arg is None:
        return b"#" + CR
    if isinstance(arg, str):
        if arg.upper() != "C":
            raise RoboteqError(f"history argument must be 'C' or an interval, got {arg!r}")
        return b"# C" + CR
    return f"# {_int(arg, 'history interval ms', 1, 32000)}".encode("ascii") + CR


def encode_stream(queries: list[bytes], interval_ms: int) -> bytes:
    """One write that defines the telemetry stream and starts it (§1.7, [RQ-FBL p.257]).

    ``/"DH?","?"?A 1`` opens the stream with its first query; the next queries join it; ``# nn`` starts
    it, one line every ``nn`` ms. Each query also answers once at once, as a normal reply.
    """
    if not queries:
        raise RoboteqError("a stream needs at least one query")
    first, *rest = (q.rstrip(CR) for q in queries)
    head = b'/"' + STREAM_PREFIX + b'","' + STREAM_DELIMITER + b'"' + first + CR
    return head + b"".join(q + CR for q in rest) + encode_history(_int(interval_ms, "stream interval ms", 1, 32000))


def encode_go(channel: int, value: int) -> bytes:
    """``!G cc nn``: power (open loop) or fraction of max RPM (closed loop), -1000..1000."""
    return encode_command("G", _int(channel, "channel", 1), _int(value, "G value", -1000, 1000))


def encode_motor_stop(channel: int) -> bytes:
    """``!MS cc``: stop the channel in all modes."""
    return encode_command("MS", _int(channel, "channel", 1))


def encode_emergency_stop() -> bytes:
    """``!EX``: latching emergency shutdown; FF bit 16 stays set until ``!MG``."""
    return encode_command("EX")


def encode_release_estop() -> bytes:
    """``!MG``: release the emergency-stop latch.

    The controller then applies the motor command it holds, which is the one from before ``!EX``
    unless a new ``!G``/``!MS`` came since: send the stop first, in the same write (:func:`release_lines`).
    """
    return encode_command("MG")


def release_lines(channel: int) -> list[bytes]:
    """The lines of one release write: ``!G cc 0``, ``!MG``, ``!G cc 0``.

    The leading stop replaces the held pre-e-stop command before the latch comes off; the trailing
    one covers firmware that would ignore ``!G`` while latched (the manual does not say which).
    """
    stop = encode_go(channel, 0)
    return [stop, encode_release_estop(), stop]


def encode_set_echo(enabled: bool) -> bytes:
    """``^ECHOF 1`` turns echo *off*, ``^ECHOF 0`` on; the inverted sense is why this helper exists."""
    return encode_config_set("ECHOF", 0 if enabled else 1)


def encode_watchdog(timeout_ms: int) -> bytes:
    """``^RWD nn``: serial command watchdog in ms (0 disables, factory default 1000, max 65000)."""
    return encode_config_set("RWD", _int(timeout_ms, "RWD ms", 0, 65000))


# ``^RSBR`` codes [RQ-KBL p.286]. 0 and 1 are UNCONFIRMED (cut off in the copy; inferred from the pattern).
BAUD_RATE_CODES: Mapping[tuple[int, bool], int] = {
    (115200, False): 0, (57600, False): 1, (38400, False): 2, (19200, False): 3, (9600, False): 4,
    (115200, True): 5, (57600, True): 6, (38400, True): 7, (19200, True): 8, (9600, True): 9,
}


def encode_set_baud(
    rate: int, *, inverted: bool = False, codes: Mapping[tuple[int, bool], int] = BAUD_RATE_CODES
) -> bytes:
    """``^RSBR n`` for an RS232 rate; ``codes`` is a parameter because codes 0/1 are UNCONFIRMED."""
    try:
        return encode_config_set("RSBR", codes[(rate, inverted)])
    except KeyError:
        raise RoboteqError(f"no RSBR code for {rate} bps (inverted={inverted})") from None


def encode_presence_probe() -> bytes:
    """ASCII QRY (0x05); a live controller answers 0x06 (:class:`PresenceAck`), no CR."""
    return b"\x05"


def batch(*commands: bytes) -> bytes:
    """Join encoded commands with ``_`` into one write, as Roboteq's ROS driver does (§1.2)."""
    return b"".join(c.rstrip(CR) + b"_" for c in commands)


# --------------------------------------------------------------------------------------------- scaling
# Divisors rather than factors so 123 -> 12.3 exactly as printed, not 12.300000000000001.
RAW_PER_AMP = 10  # ?A and ?BA: amps x10 (§1.5)
RAW_PER_VOLT = 10  # ?V fields 1 and 2: volts x10
RAW_PER_FIVE_V_VOLT = 1000  # ?V field 3: the 5 V output in millivolts

FAULT_FLAGS: Mapping[int, str] = {  # ?FF, [RQ-KBL p.253; RQ-FBL p.223]
    1: "overheat",
    2: "overvoltage",
    4: "undervoltage",
    8: "short_circuit",
    16: "emergency_stop",
    32: "sensor_fault",  # v1.8 "brushless sensor fault"; v2.0 "motor/sensor setup fault"
    64: "mosfet_failure",
    128: "default_config_loaded",  # default configuration loaded at startup
}
STATUS_FLAGS: Mapping[int, str] = {  # ?FS, [RQ-KBL p.255]
    1: "serial_mode", 2: "pulse_mode", 4: "analog_mode", 8: "power_stage_off",
    16: "stall_detected", 32: "at_limit", 64: "unused", 128: "script_running",
}
STATUS_FLAGS_SPEKTRUM: Mapping[int, str] = {  # models with a Spektrum radio: f4 inserted, f4-f6 move up
    1: "serial_mode", 2: "pulse_mode", 4: "analog_mode", 8: "spektrum_mode",
    16: "power_stage_off", 32: "stall_detected", 64: "at_limit", 128: "script_running",
}
MOTOR_FLAGS: Mapping[int, str] = {  # ?FM cc, [RQ-KBL p.254]; f2-f4 clear when the command returns to 0
    1: "amps_limit", 2: "stalled", 4: "loop_error", 8: "safety_stop",
    16: "forward_limit", 32: "reverse_limit", 64: "amps_trigger",
}


@dataclass(frozen=True, slots=True)
class Voltages:
    """``?V``: internal/drive volts, battery volts, 5 V output volts; ``None`` where not in the reply."""

    internal: float | None
    battery: float | None
    five_volt: float | None


@dataclass(frozen=True, slots=True)
class Temperatures:
    """``?T`` in °C: MCU/IC, channel 1 heatsink, channel 2 heatsink; ``None`` where not in the reply."""

    mcu: int | None
    channel1: int | None
    channel2: int | None


def _expect(reply: Reply, name: str) -> tuple[int, ...]:
    if not isinstance(reply, Reply) or reply.name != name:
        raise RoboteqError(f"expected a {name}= reply, got {reply!r}")
    return reply.values


def _fields(reply: Reply, name: str, channel: int | None, count: int) -> list[int | None]:
    """Place the values of a full (``channel=None``) or single-field reply at their 1-based positions.

    A single-field reply cannot say which field it is, so the caller passes the channel it queried.
    Extra fields (newer firmware) are ignored, missing ones are ``None``.
    """
    values = _expect(reply, name)
    out: list[int | None] = [None] * count
    if channel is None:
        for i, v in enumerate(values[:count]):
            out[i] = v
    else:
        if len(values) != 1 or not 1 <= channel <= count:
            raise RoboteqError(f"{reply!r} is not a single-field answer to ?{name} {channel}")
        out[channel - 1] = values[0]
    return out


def motor_amps(reply: Reply) -> tuple[float, ...]:
    """``A=`` per channel in amps (raw is amps x10, signed)."""
    return tuple(v / RAW_PER_AMP for v in _expect(reply, "A"))


def battery_amps(reply: Reply) -> tuple[float, ...]:
    """``BA=`` per channel in amps (raw x10)."""
    return tuple(v / RAW_PER_AMP for v in _expect(reply, "BA"))


def voltages(reply: Reply, channel: int | None = None) -> Voltages:
    """``V=vint:vbat:v5`` (or the one field of ``?V channel``) in volts; field 3 is millivolts raw."""
    vint, vbat, v5 = _fields(reply, "V", channel, 3)
    return Voltages(
        None if vint is None else vint / RAW_PER_VOLT,
        None if vbat is None else vbat / RAW_PER_VOLT,
        None if v5 is None else v5 / RAW_PER_FIVE_V_VOLT,
    )


def temperatures(reply: Reply, channel: int | None = None) -> Temperatures:
    """``T=mcu:ch1:ch2`` (or the one field of ``?T n``) in integer °C, no scaling."""
    return Temperatures(*_fields(reply, "T", channel, 3))


def encoder_counts(reply: Reply) -> tuple[int, ...]:
    """``C=`` absolute encoder counts (signed 32-bit) per channel."""
    return _expect(reply, "C")


def encoder_rpm(reply: Reply) -> tuple[int, ...]:
    """``S=`` encoder speed in RPM per channel."""
    return _expect(reply, "S")


def flag_names(value: int, table: Mapping[int, str]) -> frozenset[str]:
    """Names of the set bits; bits absent from ``table`` are named ``fN`` (bit n = 2**(n-1)) not dropped,
    since v2.0 widened FF to 16 bits and newer firmware may add flags."""
    if value < 0:
        raise RoboteqError(f"flag word must be non-negative, got {value}")
    names = set()
    bit, n = 1, 1
    while bit <= value:
        if value & bit:
            names.add(table.get(bit, f"f{n}"))
        bit, n = bit << 1, n + 1
    return frozenset(names)


def _single(reply: Reply, name: str) -> int:
    values = _expect(reply, name)
    if len(values) != 1:
        raise RoboteqError(f"expected one value in {reply!r}")
    return values[0]


def fault_flags(reply: Reply) -> frozenset[str]:
    """``FF=n`` as fault names; empty means no fault."""
    return flag_names(_single(reply, "FF"), FAULT_FLAGS)


def status_flags(reply: Reply, *, spektrum: bool = False) -> frozenset[str]:
    """``FS=n`` as status names; ``spektrum`` selects the shifted layout of Spektrum-radio models."""
    return flag_names(_single(reply, "FS"), STATUS_FLAGS_SPEKTRUM if spektrum else STATUS_FLAGS)


def motor_flags(reply: Reply) -> tuple[frozenset[str], ...]:
    """``FM=`` per channel (``?FM`` may return one value per channel) as motor-flag names."""
    return tuple(flag_names(v, MOTOR_FLAGS) for v in _expect(reply, "FM"))


def decode_reply(reply: Reply, *, channel: int | None = None, spektrum: bool = False) -> dict[str, object]:
    """One-stop physical view of a reply for logging/telemetry; unknown names come back as ``raw``.

    ``channel`` is the channel/field that was queried (needed for single-field ``?V n``/``?T n``).
    """
    n = reply.name
    if n == "V":
        v = voltages(reply, channel)
        return {"internal_volts": v.internal, "battery_volts": v.battery, "five_volt_volts": v.five_volt}
    if n == "T":
        t = temperatures(reply, channel)
        return {"mcu_celsius": t.mcu, "channel1_celsius": t.channel1, "channel2_celsius": t.channel2}
    if n == "FS":
        return {"status_flags": status_flags(reply, spektrum=spektrum)}
    simple = {"A": ("motor_amps", motor_amps), "BA": ("battery_amps", battery_amps),
              "C": ("encoder_counts", encoder_counts), "S": ("encoder_rpm", encoder_rpm),
              "FF": ("fault_flags", fault_flags), "FM": ("motor_flags", motor_flags)}
    if n in simple:
        key, fn = simple[n]
        return {key: fn(reply)}
    return {"raw": reply.values}
