"""The shipped systemd unit passes ``systemd-analyze verify`` and rates "OK" or better in
``systemd-analyze security --offline``; udev and networkd files keep their expected shape."""

from __future__ import annotations

import re
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
SYSTEMD = ROOT / "systemd"
ANALYZE = shutil.which("systemd-analyze")
needs_analyze = pytest.mark.skipif(ANALYZE is None, reason="systemd-analyze is not installed")


def unit_copy(tmp_path: Path, extra: str = "") -> Path:
    """verify needs ExecStart's binary to exist on this machine: point it at this Python."""
    text = (SYSTEMD / "idrive.service").read_text(encoding="utf-8")
    text, n = re.subn(r"^ExecStart=.*$", f"ExecStart={sys.executable} -m idrive.cli run", text, flags=re.M)
    assert n == 1
    p = tmp_path / "idrive.service"
    p.write_text(text.replace("[Service]\n", f"[Service]\n{extra}"), encoding="utf-8")
    return p


def analyze(*args: str, cwd: Path) -> subprocess.CompletedProcess[str]:
    assert ANALYZE is not None
    return subprocess.run([ANALYZE, *args], cwd=cwd, capture_output=True, text=True, timeout=60)


@needs_analyze
def test_verify_passes_and_catches_a_planted_fault(tmp_path: Path) -> None:
    ok = analyze("verify", "--man=no", str(unit_copy(tmp_path)), cwd=tmp_path)
    assert ok.returncode == 0, ok.stderr
    assert "idrive.service" not in ok.stderr  # no warnings about our unit
    (tmp_path / "bad").mkdir()
    bad = analyze("verify", "--man=no", str(unit_copy(tmp_path / "bad", "WatchdogSecs=5s\n")), cwd=tmp_path)
    assert bad.returncode != 0 or "Unknown key" in bad.stderr


@needs_analyze
def test_security_exposure_is_ok_or_better(tmp_path: Path) -> None:
    r = analyze("security", "--offline=yes", str(unit_copy(tmp_path)), cwd=tmp_path)
    m = re.search(r"Overall exposure level for idrive\.service: ([\d.]+) (\w+)", r.stdout)
    assert m is not None, r.stdout + r.stderr
    score, rating = float(m.group(1)), m.group(2)
    assert rating in ("PERFECT", "SAFE", "OK"), (score, rating)
    assert score <= 2.0


def test_unit_has_the_promised_settings() -> None:
    text = (SYSTEMD / "idrive.service").read_text(encoding="utf-8")
    keys = dict(re.findall(r"^(\w+)=(.*)$", text, flags=re.M))
    for key, value in {"Type": "notify", "NotifyAccess": "main", "Restart": "on-failure", "User": "idrive",
                       "SupplementaryGroups": "dialout", "RuntimeDirectory": "idrive",
                       "ProtectSystem": "strict", "NoNewPrivileges": "yes", "PrivateDevices": "no"}.items():
        assert keys.get(key) == value, key
    assert "WatchdogSec" in keys and "StateDirectory" in keys
    assert "AF_CAN" in keys["RestrictAddressFamilies"]
    assert "PrivateNetwork" not in keys  # it would hide can0
    sysusers = (SYSTEMD / "idrive.sysusers").read_text(encoding="utf-8")
    assert "m idrive dialout" in sysusers


def test_udev_rules_and_can_network() -> None:
    rules = [ln for ln in (SYSTEMD / "99-idrive.rules").read_text(encoding="utf-8").splitlines()
             if ln.strip() and not ln.startswith("#")]
    links = set()
    for line in rules:
        assert line.startswith('SUBSYSTEM=="tty", ')
        for key in ("ID_VENDOR_ID", "ID_MODEL_ID", "ID_SERIAL_SHORT"):
            assert f'ENV{{{key}}}=="' in line
        links.update(re.findall(r'SYMLINK\+="([^"]+)"', line))
        assert ', ' in line and ',  ' not in line
    assert links == {"idrive-roboteq", "idrive-imu", "idrive-trimble"}
    net = (SYSTEMD / "80-can0.network").read_text(encoding="utf-8")
    assert re.search(r"^\[Match\]\nName=can0$", net, flags=re.M)
    assert re.search(r"^BitRate=\d+K$", net, flags=re.M) and re.search(r"^RestartSec=\d+ms$", net, flags=re.M)
