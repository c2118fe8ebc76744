"""``idrive fleet simulate FIELD.toml --robots N``: a broker, the coordinator and N simulated daemons.

Each robot is ``idrive run``'s daemon in a process of its own on the simulated robot, at a fixed
speed-up of real time (``--speed``, ``idrive.fleet.simrobot``), with a ``[fleet]`` section and its
own broker credentials; the robots stand at the near ends of rows spread over the field. Mosquitto
runs on loopback with a generated config (``idrive.fleet.broker``), or a broker given is used
(``--broker``, anonymous); the coordinator runs in this process. The summary: rows per robot,
conflicts avoided, reassignments, the field's time and energy, and one robot's time for the same
field estimated from the jobs' measured durations (every row once, a one-row headland between each).
"""

from __future__ import annotations

import asyncio
import contextlib
import os
import signal
import subprocess
import sys
import tempfile
import time
import tomllib
from collections.abc import Iterable
from pathlib import Path
from statistics import mean
from typing import Any

from idrive.config import DEFAULT_CONFIG
from idrive.config.fleet import parse_broker
from idrive.fleet.broker import COORDINATOR_USER, Broker
from idrive.fleet.coordinator import Coordinator
from idrive.fleet.plan import CoordinatorSettings, FieldPlan

# the simulator's rates, lowered for a fleet on a shared CPU: the robots' figures do not depend on them
SIM_LIGHT = {"tick_s": 0.05, "imu_rate_hz": 20.0, "slide_rate_hz": 10.0, "actuator_rate_hz": 5.0}


def toml_dumps(data: dict[str, Any], prefix: str = "") -> str:
    """Enough TOML for a config: tables, strings, numbers, booleans and lists of them."""

    def value(v: Any) -> str:
        if isinstance(v, bool):
            return "true" if v else "false"
        if isinstance(v, int | float):
            return repr(v)
        if isinstance(v, str):
            return '"' + v.replace("\\", "\\\\").replace('"', '\\"') + '"'
        if isinstance(v, list):
            return "[" + ", ".join(value(x) for x in v) + "]"
        raise TypeError(f"cannot write {type(v).__name__} as TOML")

    lines = [f"{k} = {value(v)}" for k, v in data.items() if not isinstance(v, dict)]
    out = "\n".join(lines) + ("\n" if lines else "")
    for k, v in data.items():
        if isinstance(v, dict):
            name = f"{prefix}.{k}" if prefix else k
            out += f"\n[{name}]\n" + toml_dumps(v, name)
    return out


def start_rows(rows: int, n: int) -> list[int]:
    """Where N robots stand at the start: the first row of each of N even blocks."""
    return [round(i * rows / n) for i in range(n)]


class GivenBroker:
    """A broker that is already running (``--broker``): no credentials of ours, nothing to start or end."""

    def __init__(self, url: str, prefix: str = "idrive/fleet") -> None:
        parse_broker(url)
        self.url, self.prefix = url, prefix
        self.passwords: dict[str, str] = {}

    def password_file(self, user: str) -> None:
        return None

    def start(self) -> GivenBroker:
        return self

    def close(self) -> None:
        pass


# A simulated robot's status reaches the coordinator this often on the wall clock, whatever the speed:
# its status period is in robot seconds, so at 100x a 1 s period is 100 messages a second per robot,
# which a coordinator given a tenth of a core on a loaded machine fell behind on, until a robot's
# mission_end sat half a minute behind its state messages (test_three_robots_share_nine_rows stalled).
STATUS_WALL_PERIOD_S = 0.1


def robot_config(base: dict[str, Any], plan: FieldPlan, rid: str, row: int, broker: Broker | GivenBroker,
                 workdir: Path, seed: int, fleet: dict[str, Any] | None = None, speed: float = 1.0) -> Path:
    x, y = plan.point(row, 0.0)
    cfg = {**base}
    cfg["sim"] = {**base.get("sim", {}), **SIM_LIGHT, "seed": seed, "start_x_m": round(x, 4),
                  "start_y_m": round(y, 4), "start_heading_deg": plan.heading_deg}
    cfg["daemon"] = {"socket": str(workdir / f"{rid}.sock"), "log_dir": ""}  # a simulated robot records nothing
    login = {"username": rid, "password_file": broker.password_file(rid)} if broker.passwords else {}
    cfg["fleet"] = {"broker": broker.url, "robot_id": rid, "topic_prefix": broker.prefix, **login,
                    "status_period_s": min(60.0, max(1.0, speed * STATUS_WALL_PERIOD_S)), **(fleet or {})}
    path = workdir / f"{rid}.toml"
    path.write_text(toml_dumps(cfg))
    return path


class Fleet:
    """Processes of one simulated fleet; every one of them ended by ``close`` (also on failure)."""

    def __init__(self, plan: FieldPlan, robots: int, speed: float = 50.0, workdir: str | Path | None = None,
                 fleet: dict[str, Any] | None = None, settings: dict[str, Any] | None = None,
                 broker: str | None = None) -> None:
        self.plan = plan
        self.n = robots
        self.speed = speed
        self._tmp = None if workdir is not None else tempfile.TemporaryDirectory(prefix="idrive-fleet-")
        self.dir = Path(workdir if workdir is not None else self._tmp.name)  # type: ignore[union-attr]
        self.ids = [f"r{i + 1}" for i in range(robots)]
        self.broker: Broker | GivenBroker = GivenBroker(broker) if broker else Broker(self.ids,
                                                                                      workdir=self.dir / "broker")
        self.procs: dict[str, subprocess.Popen[bytes]] = {}
        self.fleet_overrides = fleet
        self.settings_overrides = settings or {}
        self.coordinator: Coordinator | None = None

    def start(self) -> Fleet:
        (self.dir / "broker").mkdir(parents=True, exist_ok=True)
        self.broker.start()
        base = tomllib.loads(Path(DEFAULT_CONFIG).read_text())
        rows = start_rows(self.plan.rows, self.n)
        env = {**os.environ, "PYTHONUNBUFFERED": "1"}
        for i, rid in enumerate(self.ids):
            path = robot_config(base, self.plan, rid, rows[i], self.broker, self.dir, seed=i + 1,
                                fleet=self.fleet_overrides, speed=self.speed)
            with open(self.dir / f"{rid}.log", "wb") as out:  # the child keeps its own descriptor
                self.procs[rid] = subprocess.Popen(
                    [sys.executable, "-m", "idrive.fleet.simrobot", "--config", str(path), "--speed", str(self.speed)],
                    stdout=out, stderr=subprocess.STDOUT, env=env, start_new_session=True)
        login = ({"username": COORDINATOR_USER, "password_file": self.broker.password_file(COORDINATOR_USER)}
                 if self.broker.passwords else {})
        settings = CoordinatorSettings.model_validate({"broker": self.broker.url, "topic_prefix": self.broker.prefix,
                                                       **login, **self.settings_overrides})
        self.coordinator = Coordinator(self.plan, settings, settings.password(), expected=self.n)
        return self

    def kill(self, rid: str) -> None:
        """SIGKILL one robot's daemon: no goodbye, its last will speaks for it."""
        p = self.procs[rid]
        if p.poll() is None:
            p.send_signal(signal.SIGKILL)
            p.wait(10)

    def close(self) -> None:
        stop_processes(self.procs.values())
        self.broker.close()
        if self._tmp is not None:
            self._tmp.cleanup()

    def __enter__(self) -> Fleet:
        try:
            return self.start()
        except BaseException:
            self.close()
            raise

    def __exit__(self, *exc: object) -> None:
        self.close()

    def dead(self) -> list[str]:
        return [f"{rid} exited {p.returncode}: {(self.dir / f'{rid}.log').read_text()[-800:]}"
                for rid, p in self.procs.items() if p.poll() is not None]

    async def run(self, timeout_s: float) -> dict[str, Any]:
        coord = self.coordinator
        assert coord is not None
        task = asyncio.create_task(coord.run())
        t0 = time.monotonic()
        try:
            await asyncio.wait_for(coord.finished.wait(), timeout_s)
        except TimeoutError:
            st = coord.status()
            keys = ("state", "job", "waiting", "out", "online")
            robots = {rid: {k: r[k] for k in keys} for rid, r in st["robots"].items()}
            raise TimeoutError(f"the field was not done in {timeout_s} s of wall time: {st['rows_done']}/{st['rows']} "
                               f"rows; robots {robots}; last events {coord.log[-4:]}") from None
        finally:
            task.cancel()
            with contextlib.suppress(asyncio.CancelledError, Exception):
                await task
        return summary(coord, time.monotonic() - t0)


def summary(coord: Coordinator, wall_s: float) -> dict[str, Any]:
    st = coord.status()
    rows_by: dict[str, list[int]] = {}
    for i, b in coord.rows.items():
        for rid, lo, hi in b.spans:
            if hi - lo > 0.05:
                rows_by.setdefault(rid, []).append(i)
    dur = coord.durations
    one = None
    if dur["row"] and dur["headland"]:
        full_rows = [d for d, whole in dur["row_whole"] if whole] or [d for d, _ in dur["row_whole"]]
        one = round(coord.plan.rows * mean(full_rows) + (coord.plan.rows - 1) * mean(dur["headland"]), 1)
    field = st["field_time_s"]
    return {"field": coord.plan.name, "robots": len(coord.robots), "rows": coord.plan.rows,
            "rows_done": st["rows_done"], "rows_per_robot": {k: sorted(set(v)) for k, v in sorted(rows_by.items())},
            "conflicts_avoided": st["conflicts_avoided"], "reassignments": st["reassignments"],
            "field_time_s": field, "one_robot_estimate_s": one,
            "ratio_to_one_robot": round(field / one, 3) if field and one else None,
            "energy_wh": st["energy_wh"], "m_per_h": st["m_per_h"], "wall_s": round(wall_s, 1),
            "overlap_m": st["overlap_m"], "spans": st["spans"], "finished": st["finished"]}


def stop_processes(procs: Iterable[subprocess.Popen[bytes]]) -> None:
    """SIGTERM every robot still running (each stops its motion and closes its recording), then wait;
    one that does not end in 10 s is killed."""
    procs = list(procs)
    for p in procs:
        if p.poll() is None:
            with contextlib.suppress(ProcessLookupError):
                p.terminate()
    for p in procs:
        try:
            p.wait(10)
        except subprocess.TimeoutExpired:
            p.kill()
            p.wait(5)
