"""The garbage collector's pauses, measured: a collection holds the interpreter for every thread.

A cyclic collection runs in whichever thread happens to allocate past the threshold, and while it
runs no other thread executes Python, the control loop included. A front that parses a large
request allocates enough to trigger young collections, and now and then a full one whose cost
grows with every object the process holds. Two measures keep that off the tick:

- ``freeze()`` after start-up moves everything alive then (modules, config, the method table,
  drivers) into the permanent generation, so a full collection only walks what came later;
- the pauses are timed through ``gc.callbacks`` and reported by ``control.timing``, so a late tick
  can be told apart from a slow device or a busy front.
"""

from __future__ import annotations

import gc
import time
from typing import Any


class GcWatch:
    def __init__(self) -> None:
        self._t0 = 0.0
        self.collections = [0, 0, 0]
        self.max_pause_s = [0.0, 0.0, 0.0]
        self.total_pause_s = 0.0
        self.frozen = 0

    def _on_gc(self, phase: str, info: dict[str, Any]) -> None:
        if phase == "start":
            self._t0 = time.perf_counter()
            return
        dt = time.perf_counter() - self._t0
        gen = int(info.get("generation", 0))
        self.collections[gen] += 1
        self.total_pause_s += dt
        if dt > self.max_pause_s[gen]:
            self.max_pause_s[gen] = dt

    def install(self, freeze: bool = True) -> GcWatch:
        if freeze:
            gc.collect()
            gc.freeze()
            self.frozen = gc.get_freeze_count()
        if self._on_gc not in gc.callbacks:
            gc.callbacks.append(self._on_gc)
        return self

    def uninstall(self) -> None:
        """At shutdown (a daemon run inside a test process must leave the collector as it was)."""
        if self._on_gc in gc.callbacks:
            gc.callbacks.remove(self._on_gc)
        if self.frozen:
            gc.unfreeze()
            self.frozen = 0

    def report(self) -> dict[str, Any]:
        return {"collections": list(self.collections),
                "max_pause_ms": [round(1e3 * s, 3) for s in self.max_pause_s],
                "total_pause_ms": round(1e3 * self.total_pause_s, 3), "frozen_objects": self.frozen}
