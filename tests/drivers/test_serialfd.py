"""``drivers.serialfd``: the serial port read straight from its descriptor, by period or readiness."""

from __future__ import annotations

import asyncio
import contextlib
import os
import tty
from collections.abc import AsyncIterator, Callable, Coroutine
from typing import Any

import pytest

from drivers.serialfd import FdSerial, PortGone
from idrive.vtime import run_virtual


def run(main: Coroutine[Any, Any, None]) -> None:
    run_virtual(main, io_grace_s=0.0005)


@contextlib.asynccontextmanager
async def pty(read_period_s: float = 0.0) -> AsyncIterator[tuple[int, FdSerial]]:
    master, slave = os.openpty()
    tty.setraw(master)
    port = await FdSerial.open(os.ttyname(slave), 115200, read_period_s)
    try:
        yield master, port
    finally:
        await port.close()
        with contextlib.suppress(OSError):
            os.close(master)
        os.close(slave)


def test_a_period_reads_everything_that_came_in_one_wake_up() -> None:
    async def main() -> None:
        async with pty(read_period_s=0.02) as (master, port):
            want = b"".join(bytes([i]) * 50 for i in range(40))

            async def sensor() -> None:  # a 200 Hz sensor's packets, one every 5 ms, for 0.2 s
                for i in range(40):
                    os.write(master, bytes([i]) * 50)
                    await asyncio.sleep(0.005)

            task = asyncio.create_task(sensor())
            got = bytearray()
            while len(got) < len(want):
                got += await port.read(0.5)
            await task
            assert bytes(got) == want
            assert 8 <= port.reads <= 12  # one read per 20 ms period, not one per packet (40)

    run(main())


def test_readiness_mode_and_hang_up() -> None:
    async def main() -> None:
        async with pty() as (master, port):
            assert await port.read(0.05) == b""  # nothing came: an empty read at the deadline
            os.write(master, b"hello\r")
            assert await port.read(1.0) == b"hello\r"
            os.close(master)
            with pytest.raises(PortGone):
                await port.read(1.0)
    run(main())


def test_push_mode_hands_bytes_over_and_fails_with_the_port() -> None:
    async def main() -> None:
        for period in (0.0, 0.02):
            async with pty(read_period_s=period) as (master, port):
                got: list[bytes] = []
                done = port.start_reading(got.append)
                os.write(master, b"abc")
                await asyncio.sleep(0.05)
                os.write(master, b"def")
                await asyncio.sleep(0.05)
                assert b"".join(got) == b"abcdef" and len(got) == 2
                os.close(master)
                with pytest.raises(PortGone):
                    await asyncio.wait_for(done, 1.0)

            async with pty(read_period_s=period) as (master, port):  # the handler's own failure reaches the task
                def broken(_data: bytes) -> None:
                    raise ValueError("decoder bug")
                done = port.start_reading(broken)
                os.write(master, b"x")
                with pytest.raises(ValueError, match="decoder bug"):
                    await asyncio.wait_for(done, 1.0)
    run(main())


def test_pushed_reads_of_one_period_fall_on_one_grid_and_readiness_hands_over(
        monkeypatch: pytest.MonkeyPatch) -> None:
    """Two ports pushed at 20 ms, started at odd moments (the IMU's and the Roboteq's): each reads at
    the whole multiples of 20 ms of the loop's time, so both share one wake-up per period. A port
    read on readiness for its set-up switches to the period when pushing starts.

    Which instants bring bytes is the kernel's to say (a pty hands bytes over when its worker runs,
    later on a loaded machine), so the shared grid is asserted on the wake-ups themselves: every
    look at a port (``read_now``, bytes or not) is recorded, and a read of one port at an instant the
    other has no read for is only one where the other looked too and found nothing."""

    def on_grid(ts: list[float]) -> list[int]:
        """Each instant as its whole number of 20 ms periods; fails on an instant off the grid."""
        ks = [round(t / 0.02) for t in ts]
        assert all(abs(t / 0.02 - k) < 1e-6 for t, k in zip(ts, ks, strict=True)), ts
        return ks

    async def main() -> None:
        loop = asyncio.get_running_loop()
        async with pty(read_period_s=0.02) as (m1, p1), pty() as (m2, p2):
            os.write(m2, b"setup-reply")
            assert await p2.read(0.5) == b"setup-reply"  # readiness: the loop watches its descriptor
            times: dict[str, list[float]] = {"a": [], "b": []}  # the instants bytes were handed over
            looks: dict[str, list[float]] = {"a": [], "b": []}  # every wake-up's read, bytes or not
            for name, port in (("a", p1), ("b", p2)):
                def look(read_now: Callable[[], bytes] = port.read_now, seen: list[float] = looks[name]) -> bytes:
                    seen.append(loop.time())
                    return read_now()
                monkeypatch.setattr(port, "read_now", look)
            await asyncio.sleep(0.0037)
            d1 = p1.start_reading(lambda _d: times["a"].append(loop.time()))
            await asyncio.sleep(0.0111)
            d2 = p2.start_reading(lambda _d: times["b"].append(loop.time()), period_s=0.02)
            for i in range(30):  # bytes on both every 7 ms for 0.21 s
                os.write(m1, b"a%d" % i)
                os.write(m2, b"b%d" % i)
                await asyncio.sleep(0.007)
            await asyncio.sleep(0.03)
            wakes = {name: on_grid(ts) for name, ts in looks.items()}
            for name, ks in wakes.items():  # one look a period, each period, from its start on
                assert len(ks) >= 11 and ks == list(range(ks[0], ks[0] + len(ks))), (name, ks)
            assert wakes["b"] == [k for k in wakes["a"] if k >= wakes["b"][0]]  # one wake-up for both
            got = {name: on_grid(ts) for name, ts in times.items()}
            for name, ks in got.items():
                assert 9 <= len(ks) <= 12, (name, ks)  # a read a period, not one per arrival
                assert set(ks) <= set(wakes[name]), (name, ks)
            for name, other in (("a", "b"), ("b", "a")):
                alone = set(got[name]) - set(got[other])
                assert alone <= set(wakes[other]), (name, sorted(alone))  # the other looked then, and had nothing
            assert p2.read_period_s == 0.02 and not p2._reading
            for p, d in ((p1, d1), (p2, d2)):
                p.stop_reading()
                assert not d.done()

    run(main())


def test_a_write_the_port_cannot_take_at_once_is_queued_not_blocking() -> None:
    async def main() -> None:
        async with pty() as (master, port):
            big = bytes(range(256)) * 2048  # 512 KiB: more than a pty's buffer
            assert port.write(big)
            assert port.pending_out > 0  # returned at once, the rest queued
            got = bytearray()
            os.set_blocking(master, False)
            for _ in range(2000):
                with contextlib.suppress(BlockingIOError):
                    got += os.read(master, 65536)
                if len(got) == len(big):
                    break
                await asyncio.sleep(0.001)
            assert bytes(got) == big and port.pending_out == 0
            await port.close()
            assert not port.write(b"late")  # closed: refused, not raised
    run(main())
