"""The coordinator's picture of the field: its robots, the jobs it gave them and the rows' worked spans."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

from idrive.fleet.plan import NEAR, covered
from idrive.wire.fleet import RobotState

TOL_M = 0.05


@dataclass
class Job:
    id: str
    robot: str
    kind: str  # "row" | "headland"
    row: int
    travel: int
    mission: dict[str, Any]
    end: int  # the edge the job starts at (headland) or drives to (row)
    cells: set[int] = field(default_factory=set)
    to_along: float = 0.0
    tool: str | None = None
    started_pose: tuple[float, float] | None = None
    energy0: float | None = None
    issued: float = 0.0
    sent: float = 0.0
    rt_start: float | None = None  # the robot's clock at start (for its leg durations)


@dataclass
class Robot:
    id: str
    state: RobotState
    online: bool = True
    placed: bool = False  # its start seen and its block given
    row: int = 0
    end: int = NEAR
    facing_in: bool = True
    travel: int = 1  # the direction it faces along the rows
    job: Job | None = None
    queue: list[dict[str, Any]] = field(default_factory=list)  # jobs planned ahead (a rescue's two parts)
    block: list[int] = field(default_factory=list)
    out: str | None = None  # why it takes no more work
    rows_done: int = 0
    waiting: str | None = None
    t_first: float | None = None
    t_last: float | None = None
    resumed: tuple[str, int] | None = None  # (job, loss count) a resume was sent for
    offline_since: float | None = None  # its last will came, its job and rows kept for offline_grace_s
    instances: list[str] = field(default_factory=list)  # the daemons' runs seen on its topic, latest last


@dataclass
class RowBook:
    spans: list[tuple[str, float, float]] = field(default_factory=list)  # (robot, lo, hi), near-edge along
    claimed: str | None = None
    energy_wh: float = 0.0
    orphan: bool = False

    def done(self, length: float) -> bool:
        return covered([(lo, hi) for _, lo, hi in self.spans if hi > lo], length, TOL_M)
