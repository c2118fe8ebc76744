"""``idrive bench abuse`` itself: its door attacks run against ``idrive run`` on the real drivers and report
what got in. Latencies are the bench's to print, not a test's to assert (the suite runs on loaded machines);
what is asserted is what must hold on any machine: nothing let in, no e-stop refused, nobody locked out."""

from __future__ import annotations

import os

import pytest

from idrive.bench.abuse import run_abuse
from idrive.fleet.broker import available

pytestmark = [
    pytest.mark.xdist_group("bench_abuse"),
    pytest.mark.skipif(os.geteuid() != 0, reason="the attackers become other local users (setuid): needs root"),
]

DOORS = ["rebind_host", "live_cross_origin", "escaped_estop", "uid_cap_hold"]
MQTT = ["mqtt_clientid_takeover", "mqtt_retained_replay", "mqtt_duplicate_id"]


def test_the_door_attacks_get_nothing_and_every_fresh_estop_is_executed() -> None:
    names = DOORS + ([] if available() else MQTT)
    result = run_abuse(1.5, attacks=names, out=lambda _s: None)
    for name in names:
        row = result[name]
        assert row["daemon_alive"], name
        assert row["accepted"] == 0, (name, row["attacker"])
        assert row["fresh_estops"] >= 1 and row["fresh_estop_failures"] == 0, (name, row["fresh_errors"])
        assert row["lockouts"] == 0, (name, row["fresh_errors"])
        assert row["faults"] == [], (name, row["faults"])
    assert result["escaped_estop"]["attacker"]["tries"] >= 3
    assert result["rebind_host"]["attacker"]["tries"] >= 6
    if not available():
        assert result["mqtt_duplicate_id"]["attacker"]["named"]
