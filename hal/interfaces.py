"""The async interfaces every backend implements, and what a backend is given to work with.

A backend only does I/O: it opens its device, turns bytes into ``hal.messages`` and hands them to
``publish``, and turns commands into bytes. Limits, sequencing and safety belong to the daemon
(the bleak pattern: a facade that owns the invariants over a backend that only talks).

Commands are plain synchronous methods that must not block: they queue bytes on a transport, as
``asyncio.Transport.write`` does, so the control loop never waits on a device. A backend that
cannot deliver a command says so on its link topic (``LinkState``), never by raising into the
control loop.
"""

from __future__ import annotations

import abc
from collections.abc import Awaitable, Callable
from dataclasses import dataclass, field
from typing import Any, ClassVar, Protocol

from pydantic import BaseModel, ConfigDict

from hal.clock import Clock
from hal.config import RobotGeometry, SimConfig
from hal.messages import Message


class Publish(Protocol):
    def __call__(self, msg: Message, /) -> None: ...


class Runnable(Protocol):
    """A shared resource with a task of its own (a simulated world, a CAN bus and its reader)."""

    async def run(self) -> None: ...


class NoSettings(BaseModel):
    model_config = ConfigDict(extra="forbid", strict=True, allow_inf_nan=False)


class SharedResources:
    """Things several backends share, created once by whichever backend asks first.

    The three LA25 actuators share one CAN bus; every ``sim`` backend shares one simulated world.
    The supervisor runs each resource's ``run()`` in its root TaskGroup, so a dying resource takes
    the same safe-stop path as a dying device task.
    """

    def __init__(self) -> None:
        self._items: dict[str, Any] = {}

    def get_or_create(self, key: str, factory: Callable[[], Any]) -> Any:
        if key not in self._items:
            self._items[key] = factory()
        return self._items[key]

    def get(self, key: str) -> Any | None:
        return self._items.get(key)

    def runnables(self) -> list[Runnable]:
        return [v for v in self._items.values() if callable(getattr(v, "run", None))]

    async def aclose(self) -> None:
        for v in reversed(list(self._items.values())):
            close: Callable[[], Awaitable[None]] | None = getattr(v, "aclose", None)
            if close is not None:
                await close()
        self._items.clear()


@dataclass
class DeviceContext:
    clock: Clock
    publish: Publish
    geometry: RobotGeometry
    sim: SimConfig
    resources: SharedResources = field(default_factory=SharedResources)


class Device(abc.ABC):  # noqa: B024 - the kinds below add the abstract methods
    """One device. ``start`` opens and sets it up (and raises ``DeviceError`` with a clear message);
    ``run`` is its long-running I/O task, reconnecting by itself where that makes sense; ``close``
    releases it."""

    Settings: ClassVar[type[BaseModel]] = NoSettings
    kind: ClassVar[str] = "device"

    def __init__(self, name: str, settings: BaseModel, ctx: DeviceContext) -> None:
        self.name = name
        self.settings = settings
        self.ctx = ctx

    async def start(self) -> None:  # noqa: B027 - optional hook
        """Open and set up. Default: nothing to do."""

    async def run(self) -> None:  # noqa: B027 - optional hook
        """Long-running I/O. Default: nothing to run."""

    async def close(self) -> None:  # noqa: B027 - optional hook
        """Release the device. Default: nothing to release."""


class SlideDrive(Device):
    """The slide's DC motor controller. Positive command moves the slide towards the front."""

    kind = "slide"

    @abc.abstractmethod
    def drive(self, command: float) -> None:
        """Apply a setpoint in -1..1. Every call is a real setpoint and feeds the controller's watchdog."""

    @abc.abstractmethod
    def stop(self) -> None:
        """Controlled stop (motor command 0)."""

    @abc.abstractmethod
    def emergency_stop(self) -> None:
        """Latching stop in the controller itself (Roboteq !EX) until ``release``."""

    @abc.abstractmethod
    def release(self) -> None:
        """Clear the controller's emergency stop. The motor stays stopped until a new setpoint."""


class Actuator(Device):
    """A linear actuator (spike or tool): position control with a hold."""

    kind = "actuator"

    @abc.abstractmethod
    def move_to(self, position_mm: float, speed_pct: float = 100.0) -> None: ...

    @abc.abstractmethod
    def stop(self) -> None:
        """Stop and hold where it is."""


class Imu(Device):
    kind = "imu"


class PositionSensor(Device):
    kind = "position"


class DeviceSimulator(abc.ABC):
    """A protocol-level simulator: speaks a device's real bytes (on a pty, a virtual CAN bus...),
    driven by the simulated world, so the *real* driver runs unchanged against it.

    ``start`` opens the endpoint and returns the settings the driver must use to reach it (e.g.
    ``{"port": "/dev/pts/7"}``); the daemon lays them over the driver's configured settings. So a
    driver never knows it is talking to a simulator, and ``drivers`` never import ``sim_backends``.
    """

    def __init__(self, name: str, ctx: DeviceContext) -> None:
        self.name = name
        self.ctx = ctx

    @abc.abstractmethod
    async def start(self) -> dict[str, Any]: ...

    async def run(self) -> None:  # noqa: B027 - optional hook
        """Serve the endpoint; most simulators are driven by the world's tick instead."""

    async def close(self) -> None:  # noqa: B027 - optional hook
        """Close the endpoint (closing a pty is what an unplug looks like to the driver)."""


DEVICE_KINDS: dict[str, type[Device]] = {
    "slide": SlideDrive,
    "actuator": Actuator,
    "imu": Imu,
    "position": PositionSensor,
}
