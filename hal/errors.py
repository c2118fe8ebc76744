"""Errors a backend raises to say what is wrong in words a field engineer can act on."""


class HalError(Exception):
    """Base of every HAL error."""


class BackendNotFound(HalError):
    """The config names a backend the registry does not know, or whose module cannot load."""


class DeviceError(HalError):
    """A device could not be opened or set up; the message names the device, the port and the
    config field that chose it."""

    def __init__(self, device: str, message: str, field: str | None = None) -> None:
        self.device = device
        self.field = field
        where = f" (config: {field})" if field else ""
        super().__init__(f"{device}: {message}{where}")


class LinkDown(DeviceError):
    """The link to a running device was lost."""
