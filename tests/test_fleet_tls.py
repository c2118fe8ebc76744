"""``mqtts`` against a real Mosquitto with certificates made here by ``openssl``: a CA, the broker's certificate
for 127.0.0.1 and localhost, a client certificate the broker requires, and a second CA that vouches for
none of them. Skipped, with the reason, where openssl or Debian's mosquitto is missing; every daemon and
the broker are ended in ``finally`` blocks."""

from __future__ import annotations

import asyncio
import contextlib
import json
import shutil
import socket
import ssl
import subprocess
from pathlib import Path
from typing import Any

import pytest
from pydantic import ValidationError

from idrive.config import validate_config
from idrive.errors import InputError
from idrive.fleet.broker import COORDINATOR_USER, TlsFiles, available
from idrive.fleet.coordinator import Coordinator
from idrive.fleet.plan import CoordinatorSettings
from tests.fleet_helpers import Robots, all_of

OPENSSL = shutil.which("openssl")
pytestmark = [pytest.mark.skipif(available() is not None, reason=str(available())),
              pytest.mark.skipif(OPENSSL is None, reason="openssl is not installed (Debian package openssl)"),
              pytest.mark.timeout(300)]


def _openssl(*args: str) -> None:
    assert OPENSSL is not None
    subprocess.run([OPENSSL, *args], check=True, capture_output=True, timeout=60)


def _ca(d: Path, name: str) -> tuple[Path, Path]:
    _openssl("req", "-x509", "-newkey", "ec", "-pkeyopt", "ec_paramgen_curve:prime256v1", "-nodes",
             "-keyout", str(d / f"{name}.key"), "-out", str(d / f"{name}.pem"), "-days", "2", "-subj", f"/CN={name}",
             "-addext", "basicConstraints=critical,CA:TRUE", "-addext", "keyUsage=critical,keyCertSign,cRLSign")
    return d / f"{name}.pem", d / f"{name}.key"


def _leaf(d: Path, name: str, ca: tuple[Path, Path], ext: list[str]) -> tuple[Path, Path]:
    key, csr, pem, extfile = d / f"{name}.key", d / f"{name}.csr", d / f"{name}.pem", d / f"{name}.ext"
    _openssl("req", "-newkey", "ec", "-pkeyopt", "ec_paramgen_curve:prime256v1", "-nodes", "-keyout", str(key),
             "-out", str(csr), "-subj", f"/CN={name}")
    extfile.write_text("\n".join(["basicConstraints=CA:FALSE", "keyUsage=critical,digitalSignature", *ext]) + "\n")
    _openssl("x509", "-req", "-in", str(csr), "-CA", str(ca[0]), "-CAkey", str(ca[1]), "-CAcreateserial",
             "-out", str(pem), "-days", "2", "-extfile", str(extfile))
    key.chmod(0o600)
    return pem, key


@pytest.fixture
def pki(tmp_path: Path) -> dict[str, Path]:
    d = tmp_path / "pki"
    d.mkdir()
    ca, other = _ca(d, "farm-ca"), _ca(d, "other-ca")
    server = _leaf(d, "broker", ca, ["extendedKeyUsage=serverAuth", "subjectAltName=IP:127.0.0.1,DNS:localhost"])
    client = _leaf(d, "robot", ca, ["extendedKeyUsage=clientAuth"])
    for key in (ca[1], other[1]):
        key.chmod(0o600)
    return {"ca": ca[0], "other_ca": other[0], "server": server[0], "server_key": server[1], "cert": client[0],
            "key": client[1]}


def test_mqtts_joins_with_the_farm_ca_and_names_the_field_when_refused(tmp_path: Path, pki: dict[str, Path]) -> None:
    tls = TlsFiles(str(pki["ca"]), str(pki["server"]), str(pki["server_key"]), require_client_cert=True)
    cert = {"cert_file": str(pki["cert"]), "key_file": str(pki["key"])}
    fleet = {"r1": {"ca_file": str(pki["ca"]), **cert},  # as on the farm
             "r2": {"ca_file": str(pki["other_ca"]), **cert},  # a CA that does not vouch for the broker
             "r3": {"ca_file": str(pki["ca"])}}  # no client certificate, which the broker requires
    robots = Robots(tmp_path, fleet, speed=10.0, tls=tls)
    ours = ssl.create_default_context(cafile=str(pki["ca"]))
    ours.load_cert_chain(str(pki["cert"]), str(pki["key"]))
    robots.client_tls = ours

    async def scenario() -> dict[str, Any]:
        assert robots.broker.url.startswith("mqtts://127.0.0.1:")
        # r2's refusal seen from outside: the broker's certificate is the farm CA's, not the other's
        stranger = ssl.create_default_context(cafile=str(pki["other_ca"]))
        with socket.create_connection(("127.0.0.1", robots.broker.port), timeout=10) as raw, \
                pytest.raises(ssl.SSLCertVerificationError):
            stranger.wrap_socket(raw, server_hostname="127.0.0.1")
        async with robots.client() as c:
            await c.subscribe(robots.topics.all_robots("state"), qos=1)
            await c.subscribe(robots.topics.reply("r1"), qos=1)
            seen = await robots.states(c, lambda s: all_of(s, ["r1"], lambda x: x.get("online")), 90)
            pong = await robots.ping(c, "r1", "over-tls")
        failed: dict[str, Any] = {}
        async with asyncio.timeout(90):
            while len(failed) < 2:
                for rid in ("r2", "r3"):
                    with contextlib.suppress(OSError):  # its socket not there yet
                        st = (await robots.rpc(rid))["fleet"]
                        if st["last_error"]:
                            failed[rid] = st
                await asyncio.sleep(0.3)
        return {"seen": seen, "pong": pong, "failed": failed}

    try:
        robots.start()
        res = asyncio.run(scenario())
    finally:
        robots.close()
    print(json.dumps({rid: f["last_error"] for rid, f in res["failed"].items()}))
    assert res["seen"]["r1"]["online"] is True and "result" in res["pong"]  # state out, a command in and answered
    r2, r3 = res["failed"]["r2"], res["failed"]["r3"]
    assert not r2["connected"] and not r3["connected"] and "r2" not in res["seen"] and "r3" not in res["seen"]
    assert "fleet.ca_file" in r2["last_error"] and str(pki["other_ca"]) in r2["last_error"], r2["last_error"]
    assert "fleet.cert_file" in r3["last_error"] and "none given" in r3["last_error"], r3["last_error"]
    logged = [json.loads(line) for line in robots.logs["r2"].read_text().splitlines() if "fleet_connect_failed" in line]
    assert len(logged) == 1 and "fleet.ca_file" in logged[0]["why"]  # said once, not at every try


def test_tls_files_are_checked_at_start(pki: dict[str, Path]) -> None:
    base = {"broker": "mqtts://127.0.0.1:8883", "robot_id": "r1"}
    for over, expect in (
            ({"ca_file": str(pki["key"])}, f"fleet: ca_file {pki['key']}: no PEM CA certificate could be read"),
            ({"ca_file": str(pki["ca"]), "cert_file": str(pki["cert"]), "key_file": str(pki["server_key"])},
             f"fleet: cert_file {pki['cert']} with key_file {pki['server_key']}: not a PEM certificate and its "
             "private key")):
        with pytest.raises(InputError) as exc:
            validate_config({"fleet": {**base, **over}})
        assert any(e.startswith(expect) for e in exc.value.errors), exc.value.errors
    ok = validate_config({"fleet": {**base, "ca_file": str(pki["ca"]), "cert_file": str(pki["cert"]),
                                    "key_file": str(pki["key"])}}).fleet
    assert ok is not None and ok.ca_file == str(pki["ca"])


# paho-mqtt leaves the TLS socket of a failed handshake for the collector to close (it is, with a
# ResourceWarning): no descriptor is kept, so the warning is paho's, not the coordinator's
@pytest.mark.filterwarnings("ignore::ResourceWarning", "ignore::pytest.PytestUnraisableExceptionWarning")
@pytest.mark.parametrize(("ca", "joins"), [("ca", True), ("other_ca", False)])
def test_the_coordinator_joins_over_mqtts_with_its_ca_and_not_without(tmp_path: Path, pki: dict[str, Path],
                                                                      ca: str, joins: bool) -> None:
    """``[coordinator]`` takes the same TLS keys as a robot's ``[fleet]``: an mqtts:// broker is never
    reached in clear, and a CA that does not vouch for the broker keeps the coordinator off it."""
    tls = TlsFiles(str(pki["ca"]), str(pki["server"]), str(pki["server_key"]), require_client_cert=True)
    robots = Robots(tmp_path, {}, speed=10.0, tls=tls)

    async def scenario() -> bool:
        settings = CoordinatorSettings.model_validate({
            "broker": robots.broker.url, "username": COORDINATOR_USER,
            "password_file": robots.broker.password_file(COORDINATOR_USER), "ca_file": str(pki[ca]),
            "cert_file": str(pki["cert"]), "key_file": str(pki["key"])})
        coord = Coordinator(robots.plan, settings, settings.password())
        task = asyncio.create_task(coord.run())
        try:
            async with asyncio.timeout(8.0 if not joins else 60.0):
                while not coord.connected:
                    await asyncio.sleep(0.05)
            return True
        except TimeoutError:
            return False
        finally:
            task.cancel()
            with contextlib.suppress(asyncio.CancelledError, BaseExceptionGroup):
                await task

    try:
        robots.start(spawn=False)
        connected = asyncio.run(scenario())
    finally:
        robots.close()
    assert connected is joins


def test_coordinator_tls_keys_are_checked_like_a_robots(pki: dict[str, Path]) -> None:
    with pytest.raises(ValidationError, match="ca_file, cert_file and key_file need an mqtts:// broker"):
        CoordinatorSettings.model_validate({"broker": "mqtt://127.0.0.1:1883", "ca_file": str(pki["ca"])})
    with pytest.raises(ValidationError, match="no PEM CA certificate could be read"):
        CoordinatorSettings.model_validate({"broker": "mqtts://127.0.0.1:8883", "ca_file": str(pki["key"])})
