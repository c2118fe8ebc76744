"""The hardware abstraction layer: typed messages, async device interfaces, and the backend registry.

Nothing here imports a backend; ``hal.registry`` finds them by name.
"""

from hal.clock import Clock
from hal.config import RobotGeometry, SimConfig
from hal.errors import BackendNotFound, DeviceError, HalError, LinkDown
from hal.interfaces import Actuator, Device, DeviceContext, Imu, PositionSensor, SharedResources, SlideDrive
from hal.messages import (
    ActuatorCommand,
    ActuatorState,
    DeviceFault,
    ImuSample,
    LinkState,
    Message,
    PrismFix,
    RawFrame,
    SlideCommand,
    SlideTelemetry,
    SpikeMode,
    ToolMode,
    topic_for,
)

__all__ = [
    "Actuator",
    "ActuatorCommand",
    "ActuatorState",
    "BackendNotFound",
    "Clock",
    "Device",
    "DeviceContext",
    "DeviceError",
    "DeviceFault",
    "HalError",
    "Imu",
    "ImuSample",
    "LinkDown",
    "LinkState",
    "Message",
    "PositionSensor",
    "PrismFix",
    "RawFrame",
    "RobotGeometry",
    "SharedResources",
    "SimConfig",
    "SlideCommand",
    "SlideDrive",
    "SlideTelemetry",
    "SpikeMode",
    "ToolMode",
    "topic_for",
]
