"""A progress line on stderr for long commands (``soak``, ``bench``, the ``log`` verbs on big files).

Only on a terminal: piped or redirected, a command's stderr stays free of carriage returns. The line
is rewritten in place (``\\r``) when its text changes and wiped by ``close()``, so a result printed
after it starts on a clean line.
"""

from __future__ import annotations

import sys
from typing import IO


class Progress:
    """``update(done)`` of ``total``: ``label: 42 %`` (and a note); nothing unless ``stream`` is a tty."""

    def __init__(self, total: float, label: str, stream: IO[str] | None = None, min_total: float = 0) -> None:
        self.total = max(float(total), 1e-12)
        self.label = label
        self.stream = stream or sys.stderr
        self.on = _isatty(self.stream) and total >= min_total
        self._last = ""
        self._width = 0

    def update(self, done: float, note: str = "") -> None:
        if not self.on:
            return
        pct = int(100 * min(max(done / self.total, 0.0), 1.0))
        text = f"{self.label}: {pct:3d} %" + (f"  {note}" if note else "")
        if text != self._last:
            self._last = text
            pad = " " * max(0, self._width - len(text))
            self._width = len(text)
            self.stream.write(f"\r{text}{pad}")
            self.stream.flush()

    def close(self) -> None:
        if self.on and self._width:
            self.stream.write("\r" + " " * self._width + "\r")
            self.stream.flush()
            self._width, self._last = 0, ""


def _isatty(stream: IO[str]) -> bool:
    try:
        return bool(stream.isatty())
    except (AttributeError, ValueError):
        return False
