"""With daemon.log_dir set, the daemon records every bus message, RPC requests and replies included,
and closes the file on stop; log.rotate closes one file and opens the next."""

from __future__ import annotations

from pathlib import Path
from typing import Any

from mcap.reader import make_reader

from idrive.daemon.ctl import Client
from idrive.daemon.service import Daemon
from tests.daemon_helpers import run_in_process, sim_cfg


def test_rpc_requests_and_replies_are_in_the_recording(tmp_path: Path) -> None:
    logs = tmp_path / "logs"
    cfg = sim_cfg(**{"daemon.log_dir": str(logs)})

    async def scenario(d: Daemon) -> Any:
        c = await Client.connect(tmp_path / "d.sock")
        await c.call("status")
        await c.call("estop", {"reason": "recorded"})
        rotate = await c.call("log.rotate")
        await c.call("status")
        await c.close()
        return rotate

    rotate = run_in_process(cfg, tmp_path / "d.sock", scenario)
    files = sorted(logs.glob("*.mcap"))
    assert len(files) == 2 and rotate == {"closed": str(files[0]), "current": str(files[1])}
    topics = []
    for path in files:
        with path.open("rb") as f:
            topics += [ch.topic for _, ch, _ in make_reader(f).iter_messages(topics=["/rpc/request", "/rpc/reply"])]
    assert topics.count("/rpc/request") >= 4 and topics.count("/rpc/reply") >= 4
