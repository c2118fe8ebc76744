"""One or more worked examples per verb, shown in its ``--help`` above the exit codes.

Keyed by the verb's ``prog`` (``idrive log info``); ``tests/test_cli_help.py`` checks that every verb
has one. Each line is a command a field engineer can paste, with what it does after ``#``.
"""

from __future__ import annotations

EXAMPLES: dict[str, list[str]] = {
    "idrive": [
        "idrive simulate configs/missions/demo.toml        # drive the simulated robot, print the summary",
        "idrive run --config configs/tablet.toml           # the daemon on the robot",
        "idrive ctl status                                  # ask the daemon",
    ],
    "idrive config": ["idrive config check configs/tablet.toml", "idrive config schema --markdown > docs/config.md"],
    "idrive config check": [
        "idrive config check configs/tablet.toml            # ok, or every error with its field (exit 2)",
        "idrive config check --strict configs/tablet.toml   # also open its ports and CAN: exit 4 if missing",
    ],
    "idrive config schema": [
        "idrive config schema > config.schema.json          # JSON Schema, for an editor",
        "idrive config schema --markdown > docs/config.md   # the reference page",
    ],
    "idrive fsm": ["idrive fsm --format markdown                       # the state tables"],
    "idrive simulate": [
        "idrive simulate configs/missions/paper-straight.toml --json          # one JSON object",
        "idrive simulate configs/missions/field.toml --log run.mcap --seed 3  # record every message",
        "idrive simulate configs/missions/demo.toml --faults configs/faults/example.toml",
    ],
    "idrive demo": ["idrive demo --speed 120                           # demo.toml at 120 simulated s per s"],
    "idrive decode": [
        "idrive decode vn100 examples/vn100.bin             # one JSON line per message",
        "idrive decode la25 examples/la25.log --stats       # counts and throughput",
        "candump -L can0 | idrive decode la25 -             # live, from stdin",
    ],
    "idrive bench": [
        "idrive bench                                       # every performance figure, a rounded table",
        "idrive bench --quick --json > bench.json           # full precision, one JSON object",
        "idrive bench nav --seeds 2 --length-m 50           # the pose and rows against the truth",
    ],
    "idrive log": ["idrive log info run.mcap", "idrive log check run.mcap || idrive log recover run.mcap ok.mcap"],
    "idrive log info": ["idrive log info run.mcap                           # topics, rates, faults, the run's figures",
                        "idrive log info run.mcap --json"],
    "idrive log check": ["idrive log check killed.mcap                       # exit 6: damaged or truncated"],
    "idrive log replay": ["idrive log replay run.mcap                         # 0 differences expected"],
    "idrive log plot": ["idrive log plot run.mcap --out fig/                # track, actuators, power, yaw"],
    "idrive log export": ["idrive log export run.mcap --topic /power --csv --out power.csv",
                          "idrive log export run.mcap --topic /fault --json --out faults.jsonl  # one object a line"],
    "idrive log recover": ["idrive log recover killed.mcap ok.mcap   # a new file; the input is never touched"],
    "idrive log slim": ["idrive log slim run.mcap uplink.mcap       # events whole, high-rate topics at 5 Hz, no raw "
                        "frames",
                        "idrive log slim run.mcap uplink.mcap --rate 2 --force   # thinner, replacing uplink.mcap"],
    "idrive calibrate": ["idrive calibrate runs/*.mcap --out calibrated.toml # turning shifts, slip and draft"],
    "idrive run": ["idrive run --config configs/tablet.toml           # supervisor and JSON-RPC (until SIGTERM)",
                   "idrive run                                         # the all-simulated robot"],
    "idrive ctl": [
        "idrive ctl status",
        "idrive ctl mission.start steps='[{\"maneuver\":\"straight\",\"cycles\":2}]' --wait   # hold it to the end",
        "idrive ctl estop reason=\"person in the row\"        # always accepted",
        "idrive ctl estop.reset",
        "idrive ctl watch                                   # a live status line",
    ],
    "idrive soak": ["idrive soak --hours 1 --jobs 2                     # an hour of field work, random faults"],
    "idrive paper": ["idrive paper --json                               # the paper's figures, simulated"],
    "idrive field": [
        "idrive field import examples/field/rows.geojson --geo-origin 48.137,11.575,520,20 --out rows.toml",
        "idrive field export run.mcap --config site.toml --geojson worked.geojson --isoxml TASKDATA/",
    ],
    "idrive field import": [
        "idrive field import examples/field/rows.geojson --geo-origin 48.137,11.575,520,20 --out rows.toml"
        "  # fit printed as JSON",
        "idrive field import examples/field/TASKDATA --geo-origin 48.137,11.575,520,20   # ISOXML AB lines, to stdout",
    ],
    "idrive field export": [
        "idrive field export run.mcap --geo-origin 48.137,11.575,520,20 --geojson worked.geojson",
        "idrive field export run.mcap --config site.toml --isoxml TASKDATA/   # TASKDATA.XML + TLG00001.XML/.BIN",
    ],
    "idrive fleet": ["idrive fleet simulate configs/fields/fleet-9.toml --robots 3"],
    "idrive fleet run": ["idrive fleet run configs/fields/fleet-9.toml --broker mqtt://10.0.0.2:1883"
                         "   # share the rows"],
    "idrive fleet simulate": ["idrive fleet simulate configs/fields/fleet-9.toml --robots 3 --json"],
    "idrive fleet bench": ["idrive fleet bench --robots 3 --tries 20          # e-stop latency to every robot"],
}


def examples_for(prog: str) -> str | None:
    lines = EXAMPLES.get(prog)
    if not lines:
        return None
    return "examples:\n" + "\n".join(f"  {line}" for line in lines)
