"""``python -m idrive.bench.serve``: the protocol simulators in a process of their own, from a daemon config.

The serving itself is ``sim_backends.serve``; this end reads and checks the daemon's TOML (its
``[robot]``, ``[sim]`` and each device's ``simulator``), so that ``sim_backends`` never imports
``idrive``. A device whose config names the in-process ``la25`` simulator is served as ``la25_slcan``
(the same actuators behind a simulated SLCAN adapter on a pty). See ``sim_backends.serve`` for the
JSON line it prints and the ``--status`` file.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import sys
from collections.abc import Mapping, Sequence
from typing import Any

from idrive.config import AppConfig, load_config
from idrive.errors import Exit, InputError
from sim_backends.serve import SERIAL_SIMULATORS, SERVABLE, SERVED_AS, serve

# What the benches serve: every device, the serial ones by their real drivers' backends, and the LA25s
# behind the simulated SLCAN adapter (their driver on interface "lawicel").
SERIAL_BACKENDS = {"slide": "roboteq", "imu": "vn100", "position": "trimble"}
CAN_DEVICES = ("spike_left", "spike_right", "tool")
ALL_DEVICES = ",".join((*SERIAL_BACKENDS, *CAN_DEVICES))


def device_sections(endpoints: Mapping[str, Mapping[str, Any]],
                    extra: Mapping[str, Mapping[str, Any]] | None = None) -> list[str]:
    """The daemon's ``[devices.*]`` TOML for the real drivers on what the serve process printed
    (``endpoints``: its JSON line), with ``extra`` settings per device; devices not served are left out."""
    extra = extra or {}
    lines: list[str] = []
    for name, backend in SERIAL_BACKENDS.items():
        if name in endpoints:
            lines += [f"[devices.{name}]", f'backend = "{backend}"']
            lines += [f"settings.{k} = {json.dumps(v)}" for k, v in {**endpoints[name], **extra.get(name, {})}.items()]
            lines.append("")
    for name in CAN_DEVICES:  # the SLCAN adapter's pty: interface, channel, bitrate (the address is the driver's)
        if name in endpoints:
            lines += [f"[devices.{name}]", 'backend = "la25"']
            lines += [f"settings.{k} = {json.dumps(v)}" for k, v in endpoints[name].items()
                      if k in ("interface", "channel", "bitrate")]
            lines += [f"settings.{k} = {json.dumps(v)}" for k, v in extra.get(name, {}).items()]
            lines.append("")
    return lines


def parse_devices(text: str) -> list[str]:
    """``slide,imu`` -> names; ``InputError`` naming the bad one."""
    names = [n.strip() for n in text.split(",") if n.strip()]
    errors = []
    for n in names:
        if n not in SERVABLE:
            errors.append(f"{n}: unknown device; servable: {', '.join(SERVABLE)}")
    if not names:
        errors.append("no device named")
    if len(set(names)) != len(names):
        errors.append("a device is named twice")
    if errors:
        raise InputError("--devices", errors)
    return names


def simulator_for(cfg: AppConfig, name: str) -> str:
    configured = getattr(cfg.devices, name).simulator
    sim = SERVED_AS.get(configured, configured) if configured else SERVABLE[name]
    if sim not in SERIAL_SIMULATORS:
        raise InputError("config", [f"devices.{name}.simulator: {sim!r} cannot be served from another process "
                                    f"(serial simulators only: {', '.join(sorted(SERIAL_SIMULATORS))})"])
    return sim


def main(argv: Sequence[str] | None = None) -> int:
    from idrive.console.args import with_exit_table

    p = argparse.ArgumentParser(prog="python -m idrive.bench.serve",
                                description="the protocol simulators in a process of their own")
    p.add_argument("--config", default=None, help="TOML config: its [robot] and [sim] (default configs/sim.toml)")
    p.add_argument("--devices", default="slide",
                   help="comma-separated: slide, imu, position, spike_left, spike_right, tool (default slide)")
    p.add_argument("--status", default=None, help="write the motor state here, one JSON line per world tick")
    args = with_exit_table(p).parse_args(argv)
    try:
        cfg = load_config(args.config)
        devices = parse_devices(args.devices)
        for name in devices:
            simulator_for(cfg, name)
        return asyncio.run(serve(cfg.robot, cfg.sim, {n: simulator_for(cfg, n) for n in devices}, args.status))
    except InputError as exc:
        print(exc.report(), file=sys.stderr)
        return Exit.USAGE
    except OSError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return Exit.FAILED


if __name__ == "__main__":
    sys.exit(main())
