"""Retention: which recordings in ``log_dir`` to delete, oldest closed first (``recorder.keep_gb``, ``keep_days``).

Only the daemon's own files (``idrive-*.mcap``) are candidates, never the file being written nor
one waiting to be sealed, and only when a limit is set: with both limits at 0 nothing is ever
deleted (the default; the disk then fills, the recorder stops and the failsafe pauses the robot).
"""

from __future__ import annotations

import contextlib
import time
from collections.abc import Callable, Collection
from dataclasses import dataclass
from pathlib import Path

PATTERN = "idrive-*.mcap"


@dataclass(frozen=True, slots=True)
class Retention:
    log_dir: Path
    keep_bytes: int = 0  # 0: no size limit
    keep_s: float = 0.0  # 0: no age limit
    pattern: str = PATTERN

    @property
    def active(self) -> bool:
        return self.keep_bytes > 0 or self.keep_s > 0

    def plan(self, protect: Collection[Path], now: float | None = None) -> list[Path]:
        """The files to delete, oldest first; ``protect`` are never in it (open or unsealed)."""
        if not self.active:
            return []
        now = time.time() if now is None else now
        files: list[tuple[float, str, Path, int]] = []
        for p in self.log_dir.glob(self.pattern):
            with contextlib.suppress(OSError):
                st = p.stat()
                files.append((st.st_mtime, p.name, p, st.st_size))
        files.sort()
        keep = {Path(p).resolve() for p in protect}
        total = sum(size for *_, size in files)
        out: list[Path] = []
        for mtime, _name, p, size in files:
            if p.resolve() in keep:
                continue
            too_old = self.keep_s > 0 and now - mtime > self.keep_s
            too_big = self.keep_bytes > 0 and total > self.keep_bytes
            if not (too_old or too_big):
                continue
            out.append(p)
            total -= size
        return out

    def apply(self, protect: Collection[Path], now: float | None = None,
              on_delete: Callable[[Path, str], None] | None = None) -> list[Path]:
        """Delete what ``plan`` says; returns the files deleted (a file that will not go is skipped)."""
        deleted = []
        for p in self.plan(protect, now):
            try:
                p.unlink()
            except OSError as exc:
                if on_delete is not None:
                    on_delete(p, f"not deleted: {exc.strerror or exc}")
                continue
            deleted.append(p)
            if on_delete is not None:
                on_delete(p, "deleted")
        return deleted
