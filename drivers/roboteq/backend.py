"""The slide's Roboteq SDC2130 over serial/USB: set-up, telemetry, setpoints, reconnect.

Protocol facts are in ``drivers.roboteq.protocol`` (the sans-IO codec) and protocols.md §1; this
module only sequences them on a port (``drivers.roboteq.transport``):

* set-up, redone on every (re)connect: presence probe (QRY 0x05 -> ACK 0x06), ``^ECHOF 1``,
  ``# C`` (stop any query history a previous run left auto-sending), ``^RWD n`` read back with
  ``~RWD`` (the driver refuses to run with the controller's own watchdog unarmed), an explicit
  ``!G ch 0`` (the controller would otherwise resume the speed it had), then telemetry;
* telemetry: ``?A ?BA ?V ?C ?S ?FF ?FS ?FM ?T ?M``, as one stream the controller sends by itself at
  ``telemetry_hz`` (``stream``, the default: ``/"DH?","?"?A 1_..._# nn``, one line per round, nothing
  sent by the driver; a controller that sends no stream line is run in ``poll`` instead), polled by
  the driver (``poll``) or auto-sent one reply at a time by the query history (``history``, ``# nn``);
  one ``SlideTelemetry`` per round;
* raw frames: one ``RawFrame`` per read and per write, the bytes as they crossed the port (the
  replay feeds them to the decoder again);
* the watchdog is fed only by the supervisor's own setpoints (``drive``/``stop``): no keep-alive
  timer, so a stuck daemon stops the motor within ``rwd_ms``;
* e-stop is ``!EX`` in a write of its own; release is ``!G ch 0``, ``!MG``, ``!G ch 0`` in one write,
  because ``!MG`` re-applies the command the controller held before ``!EX``;
* a lost link (EIO/EOF on unplug, or no valid reply for ``silence_timeout_s``) publishes
  ``LinkState(up=False)``, then reconnects with exponential backoff and redoes the whole set-up.
"""

from __future__ import annotations

import asyncio
import collections
import math
from collections.abc import Callable
from typing import ClassVar, Literal

from pydantic import BaseModel, ConfigDict, Field, field_validator, model_validator

from drivers.roboteq.protocol import (
    FAULT_FLAGS,
    Ack,
    Decoder,
    Echo,
    Event,
    Nak,
    PresenceAck,
    Rejected,
    Reply,
    StreamLine,
    TextReply,
    encode_config_read,
    encode_emergency_stop,
    encode_go,
    encode_history,
    encode_motor_stop,
    encode_presence_probe,
    encode_query,
    encode_set_echo,
    encode_stream,
    encode_watchdog,
    flag_names,
    release_lines,
    temperatures,
    voltages,
)
from drivers.roboteq.transport import LinkLost, PortError, SerialLink
from hal.errors import DeviceError
from hal.interfaces import DeviceContext, SlideDrive
from hal.messages import DeviceFault, LinkState, RawFrame, SlideTelemetry

# How long one read may wait inside a set-up exchange before looking at the clock again. Slicing a
# long wait lets a virtual-time loop give the pty several chances to deliver (idrive.vtime).
_WAIT_SLICE_S = 0.005

# (query name, per-channel?) in the order sent; the last one closes a telemetry round.
TELEMETRY_QUERIES: tuple[tuple[str, bool], ...] = (
    ("A", True), ("BA", True), ("V", False), ("C", True), ("S", True),
    ("FF", False), ("FS", False), ("FM", True), ("T", False), ("M", True),
)

# The stream asks each query for one field, so a stream line is exactly one value per query: the slide's
# channel for per-channel ones, the battery field of ?V (2), the channel's heatsink of ?T (1 + channel).
_STREAM_FIELD: dict[str, int | None] = {"V": 2, "T": None, "FF": None, "FS": None}


#: RS232 rates the SDC2130 can be set to (^RSBR, protocols.md §1.1); USB CDC ignores the rate.
SDC2130_BAUDS = (9600, 19200, 38400, 57600, 115200)


class RoboteqSettings(BaseModel):
    # strict: "115200" is not a number; allow_inf_nan: NaN/inf pass every bound unnoticed (idrive.config)
    model_config = ConfigDict(extra="forbid", strict=True, allow_inf_nan=False)

    port: str = Field(..., description="serial device of the controller, e.g. /dev/ttyACM0 (USB) or a udev symlink")
    baud: Literal[9600, 19200, 38400, 57600, 115200] = Field(
        115200, description="RS232/USB rate, one the SDC2130 supports (^RSBR); factory default 115200 8N1")
    channel: int = Field(1, ge=1, le=2, description="motor channel of the slide on the SDC2130")
    rwd_ms: int = Field(500, ge=10, le=65000,
                        description="controller serial watchdog ^RWD (ms): no setpoint for this long stops the "
                                    "motor; read back at set-up, 0 (unarmed) is refused")
    echo_off: bool = Field(True, description="send ^ECHOF 1 at set-up (the controller echoes input by default)")
    telemetry_hz: float = Field(20.0, gt=0, le=100, description="SlideTelemetry rate (one query round each)")
    telemetry: Literal["stream", "poll", "history"] = Field(
        "stream", description="stream (default): the controller sends one line of every value per round by itself "
                              "(/\"DH?\",\"?\"... # nn), nothing goes out; a controller that sends no stream "
                              "line is polled instead; poll: the driver sends the queries every round (any "
                              "firmware); history: the controller auto-sends its query history (# nn), one reply "
                              "at a time")
    read_period_s: float = Field(0.02, ge=0, le=0.1, description=(
        "while streaming (telemetry stream or history), read the port once per period, whatever arrived, on "
        "the loop's grid, so the IMU's reads and these share one wake-up; 0: read as bytes arrive. The "
        "set-up's replies, and a polled controller's, are read as they arrive"))
    reply_timeout_s: float = Field(0.25, gt=0, le=10, description="wait for each set-up reply (probe, ^ECHOF, ~RWD)")
    probe_attempts: int = Field(3, ge=1, le=20, description="presence probes before giving up")
    silence_timeout_s: float = Field(1.0, gt=0, le=60,
                                     description="no valid reply for this long = link lost (reconnect, set-up redone)")
    reconnect_initial_s: float = Field(0.5, gt=0, le=60, description="first reconnect delay after the link is lost")
    reconnect_max_s: float = Field(10.0, gt=0, le=600,
                                   description="reconnect delay cap (the delay doubles per failure)")
    zero_count: int = Field(0, ge=-(2**31), lt=2**31,
                            description="encoder count (?C) with the slide at position 0 (the back); 32-bit")
    encoder_ppr: int = Field(100, ge=1, le=65535, description="encoder pulses per revolution as set in the controller "
                                                   "(^EPPR); converts ?S RPM to m/s with 4 counts per pulse")
    max_command: int = Field(1000, ge=1, le=1000, description="!G value sent for a setpoint of 1.0 (1000 = full)")
    stop_command: Literal["go_zero", "motor_stop"] = Field(
        "go_zero", description="stop() sends !G ch 0 (go_zero) or !MS ch (motor_stop)")

    @field_validator("port")
    @classmethod
    def _absolute(cls, v: str) -> str:
        if not v.startswith("/"):
            raise ValueError(f"must be an absolute device path such as /dev/ttyACM0, got {v!r}")
        return v

    @model_validator(mode="after")
    def _consistent(self) -> RoboteqSettings:
        if self.reconnect_max_s < self.reconnect_initial_s:
            raise ValueError("reconnect_max_s must be >= reconnect_initial_s")
        if self.silence_timeout_s <= 1.0 / self.telemetry_hz:
            raise ValueError("silence_timeout_s must be longer than one telemetry period")
        if self.telemetry == "history" and round(1000.0 / (self.telemetry_hz * len(TELEMETRY_QUERIES))) < 1:
            raise ValueError("telemetry_hz too high for history mode (one query per ms at most)")
        return self


def _reply_named(name: str) -> Callable[[Event], bool]:
    return lambda e: isinstance(e, Reply) and e.name == name


class RoboteqSlide(SlideDrive):
    Settings: ClassVar[type[BaseModel]] = RoboteqSettings

    def __init__(self, name: str, settings: BaseModel, ctx: DeviceContext) -> None:
        super().__init__(name, settings, ctx)
        assert isinstance(settings, RoboteqSettings)
        self.cfg = settings
        ch = settings.channel
        self._queries = [(q, encode_query(q, ch if per_ch else None)) for q, per_ch in TELEMETRY_QUERIES]
        self._stream_queries = [encode_query(q, (ch if per_ch else _STREAM_FIELD.get(q)) if q != "T" else 1 + ch)
                                for q, per_ch in TELEMETRY_QUERIES]
        self._mode = settings.telemetry  # "poll" after a controller that sends no stream line
        self._rpm_to_mps = 4.0 * settings.encoder_ppr / 60.0 / ctx.geometry.counts_per_m
        self._terminal = self._queries[-1][0]
        self._stop_line = encode_go(ch, 0)
        self._link: SerialLink | None = None
        self._decoder = Decoder()
        self._pending: collections.deque[Event] = collections.deque()
        self._values: dict[str, Reply] = {}
        self._ready = False
        self._ff_seen = 0
        self._last_rx_t = 0.0
        self._round_open = False
        self._last_bang_t = -math.inf
        self._last_setpoint = 0
        self._stop_first = True
        # Counters a field engineer (and the tests) can read.
        self.garbage_lines = 0
        self.last_garbage: Rejected | None = None
        self.naks = 0
        self.dropped_commands = 0
        self.incomplete_rounds = 0
        self.watchdog_lapses = 0
        self.watchdog_trips_driving = 0
        self.reconnects = 0
        self.telemetry_count = 0
        self.stream_fallbacks = 0
        self.last_error = ""

    # ---- helpers --------------------------------------------------------------------------------
    def _field(self, name: str) -> str:
        return f"devices.{self.name}.settings.{name}"

    def _now(self) -> float:
        return self.ctx.clock.now()

    def _send(self, lines: list[bytes]) -> bool:
        """One write for all ``lines`` (so ``!EX`` or a stop+setpoint pair is never split)."""
        link = self._link
        if link is None or not link.write(b"".join(lines)):
            return False
        self.ctx.publish(RawFrame(self._now(), self.name, "tx", b"".join(lines)))
        return True

    def _on_bytes(self, data: bytes) -> list[Event]:
        self.ctx.publish(RawFrame(self._now(), self.name, "rx", data))
        return self._decoder.feed(data)

    # ---- lifecycle -----------------------------------------------------------------------------
    async def start(self) -> None:
        await self._connect()
        self.ctx.publish(LinkState(self._now(), self.name, True, f"{self.cfg.port} at {self.cfg.baud} baud"))

    async def run(self) -> None:
        backoff = self.cfg.reconnect_initial_s
        while True:
            if self._link is None:
                try:
                    await self._connect()
                except DeviceError as exc:
                    self.last_error = str(exc)
                    await asyncio.sleep(backoff)
                    backoff = min(backoff * 2.0, self.cfg.reconnect_max_s)
                    continue
                backoff = self.cfg.reconnect_initial_s
                self.reconnects += 1
                self.ctx.publish(LinkState(self._now(), self.name, True, f"reconnected to {self.cfg.port}"))
            reason = await self._serve()
            self._ready = False  # commands from now on are dropped and counted
            self.last_error = reason
            # Say so first: closing may take up to CLOSE_TIMEOUT_S if the library hangs in tcdrain.
            self.ctx.publish(LinkState(self._now(), self.name, False, reason))
            await self._drop_link()
            await asyncio.sleep(backoff)

    async def close(self) -> None:
        await self._drop_link()

    async def _drop_link(self) -> None:
        self._ready = False
        link, self._link = self._link, None
        if link is not None:
            await link.close()

    async def _connect(self) -> None:
        cfg = self.cfg
        try:
            link = await SerialLink.open(cfg.port, cfg.baud)
        except PortError as exc:
            hint = " (is the user in the dialout group?)" if "ermission" in (exc.strerror or "") else ""
            raise DeviceError(self.name, f"cannot open {cfg.port}: {exc.strerror}{hint}", self._field("port")) from None
        self._link = link
        self._decoder.reset()
        self._pending.clear()
        self._values.clear()
        self._ff_seen = 0
        self._round_open = False
        try:
            await self._setup()
        except LinkLost as exc:
            await self._drop_link()
            raise DeviceError(self.name, f"{cfg.port}: link lost during set-up: {exc}", self._field("port")) from None
        except BaseException:
            await self._drop_link()
            raise
        self._ready = True
        self._last_rx_t = self._now()
        while self._pending:
            self._handle(self._pending.popleft())

    # ---- set-up ------------------------------------------------------------------------------
    async def _setup(self) -> None:
        cfg = self.cfg
        garbage0 = self.garbage_lines
        for _ in range(cfg.probe_attempts):
            self._send([encode_presence_probe()])
            if await self._wait(lambda e: isinstance(e, PresenceAck), cfg.reply_timeout_s) is not None:
                break
        else:
            link = self._link
            got = link.bytes_in if link is not None else 0
            detail = f"{got} bytes received, {self.garbage_lines - garbage0} unreadable lines" if got else "silent"
            raise DeviceError(
                self.name,
                f"no valid reply at {cfg.baud} baud: wrong baud rate or not a Roboteq "
                f"({cfg.port}, {cfg.probe_attempts} probes: {detail})",
                self._field("baud"),
            )
        if cfg.echo_off:
            await self._accepted(encode_set_echo(False))
        self._send([encode_history("C")])  # no reply by design
        await self._accepted(encode_watchdog(cfg.rwd_ms))
        rwd = await self._read_config("RWD")
        if rwd != cfg.rwd_ms:
            raise DeviceError(
                self.name,
                f"serial watchdog not armed on {cfg.port}: wrote ^RWD {cfg.rwd_ms}, read back "
                f"{'nothing' if rwd is None else f'RWD={rwd}'}; refusing to drive without it",
                self._field("rwd_ms"),
            )
        await self._accepted(self._stop_line)  # first motion command of every session: a stop
        self._last_bang_t = self._now()
        self._last_setpoint = 0
        self._stop_first = False
        self._mode = cfg.telemetry
        if cfg.telemetry == "stream":
            interval = max(1, round(1000.0 / cfg.telemetry_hz))
            self._send([encode_stream(self._stream_queries, interval)])
            wait = cfg.reply_timeout_s + 2.0 * interval / 1000.0
            if await self._wait(lambda e: isinstance(e, StreamLine), wait) is None:
                # Firmware without streams (they came with v2.0 of the manual): poll it.
                self._send([encode_history("C")])
                self._mode = "poll"
                self.stream_fallbacks += 1
                self.last_error = f"no telemetry stream from {cfg.port} within {wait:.2f} s: polling instead"
        if cfg.telemetry == "history":
            for name, line in self._queries:  # each executed query enters the 16-entry history
                self._send([line])
                if await self._wait(_reply_named(name), cfg.reply_timeout_s) is None:
                    raise DeviceError(self.name, f"no reply to {line.decode().strip()} on {cfg.port}",
                                      self._field("telemetry"))
            interval = round(1000.0 / (cfg.telemetry_hz * len(self._queries)))
            self._send([encode_history(max(1, interval))])

    async def _wait(self, pred: Callable[[Event], bool], timeout: float) -> Event | None:
        """Read until an event matching ``pred`` (returned) or ``timeout``; others are handled."""
        link = self._link
        assert link is not None
        deadline = self._now() + timeout
        while True:
            while self._pending:
                ev = self._pending.popleft()
                if pred(ev):
                    return ev
                self._handle(ev)
            remaining = deadline - self._now()
            if remaining <= 0:
                return None
            try:
                async with asyncio.timeout(min(remaining, _WAIT_SLICE_S)):
                    data = await link.read()
            except TimeoutError:
                continue
            self._pending.extend(self._on_bytes(data))

    async def _accepted(self, line: bytes) -> None:
        what = line.decode("ascii").strip()
        self._send([line])
        ev = await self._wait(lambda e: isinstance(e, Ack | Nak), self.cfg.reply_timeout_s)
        if ev is None:
            raise DeviceError(self.name, f"no reply to {what} on {self.cfg.port} within {self.cfg.reply_timeout_s} s",
                              self._field("reply_timeout_s"))
        if isinstance(ev, Nak):
            raise DeviceError(self.name, f"controller on {self.cfg.port} rejected {what}", self._field("port"))

    async def _read_config(self, name: str) -> int | None:
        self._send([encode_config_read(name)])
        named = _reply_named(name)
        ev = await self._wait(lambda e: isinstance(e, Nak) or named(e), self.cfg.reply_timeout_s)
        if isinstance(ev, Reply) and ev.values:
            return ev.values[0]
        return None

    # ---- running -----------------------------------------------------------------------------
    async def _serve(self) -> str:
        """Read and poll until the link fails; returns why."""
        reason = "stopped"  # not kept: both loops run until the link fails
        try:
            async with asyncio.TaskGroup() as tg:
                tg.create_task(self._read_loop(), name=f"{self.name}:read")
                tg.create_task(self._telemetry_loop(), name=f"{self.name}:telemetry")
        except* LinkLost as eg:
            reason = str(eg.exceptions[0])
        return reason

    async def _read_loop(self) -> None:
        link = self._link
        assert link is not None
        handle = self._handle

        def on_data(data: bytes) -> None:  # from the loop's reader callback, as the bytes arrive
            for ev in self._on_bytes(data):
                handle(ev)

        # Polled, a round's replies are read as they come: read at the poll's own period they could
        # land after the next round went out, and every round would count as incomplete.
        await link.pump(on_data, 0.0 if self._mode == "poll" else self.cfg.read_period_s)

    async def _telemetry_loop(self) -> None:
        cfg = self.cfg
        period = 1.0 / cfg.telemetry_hz
        clock = self.ctx.clock
        next_t = clock.now()
        while True:
            poll = self._mode == "poll"
            now = clock.now()
            silent = now - self._last_rx_t
            if silent > cfg.silence_timeout_s:
                raise LinkLost(f"no valid reply from {cfg.port} for {silent:.1f} s")
            if poll:
                if self._round_open:
                    self.incomplete_rounds += 1
                self._round_open = True
                self._send([line for _, line in self._queries])
            if not poll:
                # A stream needs nothing sent: wake only to watch for silence, a quarter of its timeout
                # apart, on the loop's grid (in the wake-up the ports' reads share)
                next_t = now + max(period, cfg.silence_timeout_s / 4.0)
                await clock.sleep_on_grid(next_t)
                continue
            next_t += period
            if next_t <= now:  # fell behind (a stalled loop): skip, do not burst
                next_t = now + period
            await clock.sleep_until(next_t)

    def _handle(self, ev: Event) -> None:
        if isinstance(ev, Rejected):
            self.garbage_lines += 1
            self.last_garbage = ev
            return
        self._last_rx_t = self._now()
        if isinstance(ev, StreamLine):
            self._on_stream(ev.values)
        elif isinstance(ev, Nak):
            self.naks += 1
        elif isinstance(ev, Reply):
            self._values[ev.name] = ev
            if ev.name == "FF" and ev.values:
                self._check_faults(ev.values[0])
            if ev.name == self._terminal and self._mode != "stream":  # a stream's set-up replies are one field each
                self._round_open = False
                self._publish_telemetry()
        elif isinstance(ev, Ack | Echo | PresenceAck | TextReply):
            pass

    def _check_faults(self, ff: int) -> None:
        new = ff & ~self._ff_seen
        self._ff_seen = ff
        if new <= 0:
            return
        t = self._now()
        for kind in sorted(flag_names(new, FAULT_FLAGS)):
            self.ctx.publish(DeviceFault(t, self.name, kind, f"controller fault flags FF={ff}",
                                         {"fault_flags": float(ff)}))

    def _on_stream(self, values: tuple[int, ...]) -> None:
        """A stream line: the values of TELEMETRY_QUERIES in order, one each, straight to telemetry."""
        if len(values) != len(TELEMETRY_QUERIES):
            self.garbage_lines += 1
            self.last_garbage = Rejected(f"stream line with {len(values)} values, not {len(TELEMETRY_QUERIES)}", b"")
            return
        amps, batt, volts, count, rpm, ff, fs, _fm, temp, cmd = values
        if ff != self._ff_seen:
            self._check_faults(ff)
        cpm = self.ctx.geometry.counts_per_m
        self.telemetry_count += 1
        self.ctx.publish(SlideTelemetry(
            self._now(), self.name, count, (count - self.cfg.zero_count) / cpm,
            rpm * self._rpm_to_mps, amps / 10.0, batt / 10.0, volts / 10.0, fault_flags=ff, status_flags=fs,
            temperature_c=float(temp), command=max(-1.0, min(1.0, cmd / self.cfg.max_command)),
        ))

    def _publish_telemetry(self) -> None:
        v = self._values
        if any(q not in v for q, _ in self._queries):
            return  # first rounds of a session: wait until every field has been seen once
        try:
            count = v["C"].values[0]
            rpm = v["S"].values[0]
            amps = v["A"].values[0] / 10.0
            batt_amps = v["BA"].values[0] / 10.0
            volts = voltages(v["V"]).battery
            temps = temperatures(v["T"])
            temp = temps.channel1 if self.cfg.channel == 1 else temps.channel2
            ff, fs = v["FF"].values[0], v["FS"].values[0]
            cmd = v["M"].values[0] / self.cfg.max_command
        except (IndexError, ValueError) as exc:  # firmware with other reply fields: count, carry on
            self.garbage_lines += 1
            self.last_garbage = Rejected(f"unexpected telemetry fields: {exc}", b"")
            return
        cpm = self.ctx.geometry.counts_per_m
        speed = rpm * 4.0 * self.cfg.encoder_ppr / 60.0 / cpm
        self.telemetry_count += 1
        self.ctx.publish(SlideTelemetry(
            self._now(), self.name, count, (count - self.cfg.zero_count) / cpm, speed, amps, batt_amps,
            volts if volts is not None else float("nan"), fault_flags=ff, status_flags=fs,
            temperature_c=float(temp) if temp is not None else float("nan"), command=max(-1.0, min(1.0, cmd)),
        ))

    # ---- commands (synchronous, never block) -------------------------------------------------
    def drive(self, command: float) -> None:
        value = round(max(-1.0, min(1.0, command)) * self.cfg.max_command)
        self._motion(encode_go(self.cfg.channel, value), value)

    def stop(self) -> None:
        line = self._stop_line if self.cfg.stop_command == "go_zero" else encode_motor_stop(self.cfg.channel)
        self._motion(line, 0)

    def _motion(self, line: bytes, value: int) -> None:
        if not self._ready:
            self.dropped_commands += 1
            return
        now = self._now()
        if now - self._last_bang_t > self.cfg.rwd_ms / 1000.0:
            # The controller's watchdog has stopped the motor; it would resume the old speed on the
            # next ! command, so lead with an explicit stop.
            # Normal between strokes (the supervisor sends nothing while the slide rests); while
            # driving it means the setpoints stalled, counted in ``watchdog_trips_driving``.
            self.watchdog_lapses += 1
            if self._last_setpoint != 0:
                self.watchdog_trips_driving += 1
            self._stop_first = True
        lines = [line]
        if self._stop_first and line != self._stop_line:
            lines.insert(0, self._stop_line)
        if self._send(lines):
            self._last_bang_t = now
            self._last_setpoint = value
            self._stop_first = False
        else:
            self.dropped_commands += 1

    def emergency_stop(self) -> None:
        # Sent even while a reconnect's set-up is running: an e-stop must go out if the port is open.
        if self._send([encode_emergency_stop()]):
            self._last_bang_t = self._now()
        else:
            self.dropped_commands += 1
        self._last_setpoint = 0
        self._stop_first = True

    def release(self) -> None:
        """``!G ch 0``, ``!MG``, ``!G ch 0`` in one write: the latch comes off with a stop already held.

        The SDC2130 resumes the command it held before ``!EX`` once ``!MG`` arrives (until ``^RWD``
        trips, up to ``rwd_ms`` later), so the stop must be the held command *before* the release,
        and in the same write: a separate one can arrive late under load, and the motor resumes in the gap. The trailing
        stop covers firmware that ignores ``!G`` while latched (the manual does not say); 8 bytes.
        """
        if self._send(release_lines(self.cfg.channel)):
            self._last_bang_t = self._now()
            self._stop_first = False
        else:
            self.dropped_commands += 1
            self._stop_first = True
        self._last_setpoint = 0
