"""Whether this daemon alone answers for its ``robot_id`` on the fleet's broker.

Two daemons started with one ``robot_id`` (a config copied to a spare tablet, a second ``idrive run``
left behind) log in with one name: each connection takes the other's broker session, each take-over
publishes the other's last will, and the coordinator sees one robot go offline and come back about
once a second, while commands meant for one robot reach whichever daemon holds the seat. A broker
says nothing useful to the one it cuts off (Mosquitto 2.0 closes the socket; MQTT 5's "session
taken over", 0x8E, where a broker sends it), so the evidence is the robot's own state topic: each
daemon stamps its state and its last will with an instance (``host:pid:tag``), and reads its own
topic. After this daemon has published, a state there from another instance can only come from a
second daemon with the same id:

- one arriving live while this daemon is connected (the other is connected too, under another
  client id);
- the retained one found when this daemon reconnects after losing a connection it had published
  on: a lost network leaves this daemon's own will there, a take-over leaves the other's state or
  will.

The first such sighting makes the robot a duplicate, latched until the daemon restarts (one of the two
must be reconfigured, and a seat that changes hands again must not hand work back): it names the
other instance in its log, in ``status`` (``fleet.duplicate``) and in its state (so the coordinator
leaves it out), refuses any fleet command that starts motion, and tries the broker only every
``DUPLICATE_RETRY_S`` so that the two stop cutting each other off every second.
"""

from __future__ import annotations

import os
import socket
import time
from collections.abc import Callable
from typing import Any

import structlog

from idrive.wire.fleet import RobotState

log = structlog.get_logger("idrive.fleet")

DUPLICATE_RETRY_S = 30.0  # real seconds between tries of the broker while the id is shared
STARTS_MOTION = ("mission.start", "mission.resume")
SIGHTINGS_MAX = 1000


def new_instance() -> str:
    """This daemon's run, as other daemons and the coordinator see it: host, pid and a random tag."""
    return f"{socket.gethostname()[:60]}:{os.getpid()}:{os.urandom(4).hex()}"


class Seat:
    def __init__(self, robot_id: str, instance: str | None = None,
                 clock: Callable[[], float] = time.monotonic) -> None:
        self.robot_id = robot_id
        self.instance = instance or new_instance()
        self.clock = clock
        self.published = False  # a state of ours went out in this run
        self._reconnected = False  # this connection follows one on which we had published
        self.duplicate: dict[str, Any] | None = None

    def joined(self) -> None:
        self._reconnected = self.published

    def sent_state(self) -> None:
        self.published = True

    def on_own_state(self, st: RobotState, retained: bool) -> bool:
        """A message on this robot's own state topic; True when it shows the id in use elsewhere."""
        other = st.instance
        after_loss = self._reconnected
        if retained:
            self._reconnected = False  # one retained message per subscription: judged once
        if other is None or other == self.instance or not self.published:
            return False  # ours, unstamped, or from before our first word (a previous run's last state)
        if retained:
            if not after_loss:
                return False
            how = (f"{other} took this robot's broker session: its {'state' if st.online else 'last will'} "
                   "was on the robot's state topic when this daemon reconnected")
        elif st.online:
            how = f"{other} publishes this robot's state while this daemon is connected"
        else:
            return False  # a will published live: that instance just went away (a previous run's, late)
        self._found(other, how)
        return True

    def _found(self, other: str, how: str) -> None:
        now = self.clock()
        if self.duplicate is None:
            self.duplicate = {"other": other, "how": how, "since": now, "last": now, "sightings": 1,
                              "detail": f"robot_id {self.robot_id!r} is used by another daemon ({other}); "
                                        f"this one ({self.instance}) takes no job until it restarts"}
            log.error("fleet_duplicate_robot_id", robot=self.robot_id, other=other, how=how,
                      instance=self.instance, action="no more jobs; broker tried every "
                                                     f"{DUPLICATE_RETRY_S:.0f} s")
            return
        d = self.duplicate
        d.update(other=other, how=how, last=now, sightings=min(d["sightings"] + 1, SIGHTINGS_MAX))

    def refuses(self, method: str) -> str | None:
        """Why a fleet command is refused here, or None."""
        if self.duplicate is not None and method in STARTS_MOTION:
            return f"{method} refused: {self.duplicate['detail']}"
        return None

    def retry_s(self, base_s: float) -> float:
        return max(base_s, DUPLICATE_RETRY_S) if self.duplicate is not None else base_s

    def state_note(self) -> str | None:
        d = self.duplicate
        return None if d is None else f"{d['other']}: {d['how']}"[:500]
