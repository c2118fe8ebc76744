"""``idrive ctl estop`` against a busy daemon: it tries again until it has an answer, and a robot the
daemon reports in ESTOP is exit 0. A stand-in daemon on the test's virtual-time loop answers each new
connection as the test scripts it (refused, closed, an error, an answer)."""

from __future__ import annotations

import asyncio
import json
from pathlib import Path
from typing import Any

import pytest

from idrive.cli import build_parser
from idrive.daemon.ctl import CtlError, run_ctl
from idrive.errors import Exit
from idrive.vtime import run_virtual


def ctl_args(sock: Path, *argv: str) -> Any:
    return build_parser().parse_args(["ctl", *argv, "--socket", str(sock)])


def stand_in(sock: Path, script: list[str], state: str = "ESTOP", *argv: str) -> dict[str, Any]:
    """Run ``idrive ctl estop`` against a socket whose n-th connection behaves as ``script[n]`` (the last
    one repeats): ``refuse`` (TOO_MANY_CLIENTS before reading, as an older daemon over its cap did),
    ``close`` (no answer), ``error`` (an internal error), ``ran`` (an envelope error whose data says the
    e-stop ran), ``ok``. ``status`` is answered with ``state``."""

    async def main() -> dict[str, Any]:
        seen: list[str] = []
        loop = asyncio.get_running_loop()

        async def handle(reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
            kind = script[min(len(seen), len(script) - 1)]
            seen.append(kind)
            try:
                if kind == "close":
                    return
                if kind == "refuse":
                    writer.write(b'{"jsonrpc":"2.0","error":{"code":-32004,"message":"too many clients '
                                 b'(rpc.max_clients = 16): only estop is served"},"id":null}\n')
                    return
                while line := await reader.readline():
                    req = json.loads(line)
                    reply: dict[str, Any] = {"jsonrpc": "2.0", "id": req["id"]}
                    if req["method"] == "status":
                        reply["result"] = {"state": state, "reasons": []}
                    elif kind == "ok":
                        reply["result"] = {"state": "ESTOP", "reasons": ["from ctl"]}
                    elif kind == "ran":
                        reply["error"] = {"code": -32600, "message": "Invalid Request: odd envelope",
                                          "data": {"estop": {"state": "ESTOP", "reasons": ["ran anyway"]}}}
                    else:
                        reply["error"] = {"code": -32603, "message": "Internal error"}
                    writer.write(json.dumps(reply).encode() + b"\n")
                    await writer.drain()
            finally:
                writer.close()

        server = await asyncio.start_unix_server(handle, path=str(sock))
        t0 = loop.time()
        try:
            code: int | CtlError = await run_ctl(ctl_args(sock, "estop", "reason=person in the row", *argv))
        except CtlError as exc:
            code = exc
        finally:
            server.close()
        return {"code": code, "seen": seen, "took": loop.time() - t0}

    return dict(run_virtual(main()))


def test_estop_tries_again_after_a_refusal_and_a_silent_close(tmp_path: Path,
                                                              capsys: pytest.CaptureFixture[str]) -> None:
    out = stand_in(tmp_path / "d.sock", ["refuse", "close", "ok"])
    assert out["code"] == Exit.OK and out["seen"] == ["refuse", "close", "ok"]
    assert out["took"] < 1.0  # virtual seconds: a short back-off, not the timeout
    assert json.loads(capsys.readouterr().out) == {"state": "ESTOP", "reasons": ["from ctl"]}


def test_an_error_reply_while_the_daemon_reports_estop_is_exit_0(tmp_path: Path,
                                                                 capsys: pytest.CaptureFixture[str]) -> None:
    out = stand_in(tmp_path / "d.sock", ["error"], "ESTOP")
    assert out["code"] == Exit.OK and out["seen"] == ["error"]
    printed = capsys.readouterr()
    assert json.loads(printed.out) == {"state": "ESTOP"}
    assert "the daemon reports ESTOP; its reply to the estop was error -32603: Internal error" in printed.err


def test_an_envelope_error_whose_data_says_the_estop_ran_is_exit_0(tmp_path: Path,
                                                                   capsys: pytest.CaptureFixture[str]) -> None:
    out = stand_in(tmp_path / "d.sock", ["ran"], "IDLE")  # the reply's own word wins: no status needed
    assert out["code"] == Exit.OK
    assert json.loads(capsys.readouterr().out) == {"state": "ESTOP", "reasons": ["ran anyway"]}


def test_an_error_reply_while_the_robot_is_not_stopped_is_exit_1(tmp_path: Path) -> None:
    out = stand_in(tmp_path / "d.sock", ["error"], "IDLE")
    assert isinstance(out["code"], CtlError)
    assert out["code"].exit_code == Exit.FAILED and out["code"].code == -32603


def test_estop_gives_up_at_its_timeout_and_says_what_it_last_got(tmp_path: Path) -> None:
    out = stand_in(tmp_path / "d.sock", ["refuse"], "ESTOP", "--timeout", "2")
    err = out["code"]
    assert isinstance(err, CtlError) and err.exit_code == Exit.UNREACHABLE
    assert "no answer to estop" in err.message and "in 2 s" in err.message and "-32004" in err.message
    assert len(out["seen"]) >= 5 and 2.0 <= out["took"] < 3.0


def test_estop_with_no_daemon_fails_at_once(tmp_path: Path) -> None:
    async def main() -> CtlError:
        with pytest.raises(CtlError) as info:
            await run_ctl(ctl_args(tmp_path / "absent.sock", "estop"))
        return info.value

    err = run_virtual(main())
    assert err.exit_code == Exit.UNREACHABLE and "is `idrive run` running?" in err.message
