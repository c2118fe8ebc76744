"""The file under the mcap ``Writer``: created 0640, and whole records or nothing.

The ``Writer`` hands its stream one or more whole records per ``write``. If the disk fills (or
fails) half-way through one, the half that reached the file is cut off again before the error goes
up, so the file always ends at a record boundary: what it holds is readable as it is, and
``idrive.recording.seal`` can finish it in place once there is room again. No buffering here: the
``Writer`` already builds each chunk in memory and writes it in one call (a few writes a second).
"""

from __future__ import annotations

import contextlib
import os
from pathlib import Path

FILE_MODE = 0o640  # owner writes, the group (e.g. the field engineers) reads, nobody else


class Sink:
    """A write-only file of whole records (``write``, ``tell``, ``flush``, ``fileno``, ``close``)."""

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        fd = os.open(self.path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC | getattr(os, "O_CLOEXEC", 0), FILE_MODE)
        try:
            os.fchmod(fd, FILE_MODE)  # the umask may have taken bits away; an old file may have had more
        except OSError:
            os.close(fd)
            raise
        self._fd: int | None = fd
        self._pos = 0

    def write(self, data: bytes | bytearray | memoryview) -> int:
        fd = self._require()
        view = memoryview(data)
        start = self._pos
        done = 0
        try:
            while done < len(view):
                done += os.write(fd, view[done:])
        except OSError:
            with contextlib.suppress(OSError):
                os.ftruncate(fd, start)  # never half a record: shrinking needs no space
                os.lseek(fd, start, os.SEEK_SET)
            raise
        self._pos = start + done
        return done

    def tell(self) -> int:
        return self._pos

    def flush(self) -> None:
        self._require()

    def fileno(self) -> int:
        return self._require()

    @property
    def closed(self) -> bool:
        return self._fd is None

    def close(self) -> None:
        fd, self._fd = self._fd, None
        if fd is not None:
            os.close(fd)

    def _require(self) -> int:
        if self._fd is None:
            raise ValueError("I/O operation on a closed file")
        return self._fd
