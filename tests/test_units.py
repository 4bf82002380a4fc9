"""deploy/: the systemd units and networkd files.

Guards: the keys the daemons rely on (Type=notify + WatchdogSec, since they send READY=1 and
WATCHDOG=1 via mrd.sdnotify; Restart=on-failure but not for exit 2, see mrd.cli exit codes; the
console-script names of pyproject.toml in ExecStart). When `systemd-analyze` is installed (Debian
package `systemd`), `systemd-analyze verify` also checks every unit, with ExecStart pointed at a
stub executable of the same name, since the real /opt/mrd/venv is not installed here.
"""
from __future__ import annotations

import configparser
import shutil
import subprocess
import tomllib
from pathlib import Path

import pytest

DEPLOY = Path(__file__).resolve().parent.parent / "deploy"
ROOT = DEPLOY.parent
DAEMONS = {"mrd-controller.service": ("mrd-controller", "/etc/mrd/controller.toml"),
           "mrd-plant.service": ("mrd-plant", "/etc/mrd/plant.toml")}


def parse_unit(path: Path) -> dict[str, dict[str, list[str]]]:
    """{section: {key: [values in order]}}: systemd allows repeated keys (ExecStart= of oneshots)."""
    units: dict[str, dict[str, list[str]]] = {}
    section = None
    for n, raw in enumerate(path.read_text().splitlines(), 1):
        line = raw.strip()
        if not line or line[0] in "#;":
            continue
        if line.startswith("[") and line.endswith("]"):
            section = units.setdefault(line[1:-1], {})
            continue
        assert section is not None and "=" in line, f"{path.name}:{n}: not 'Key=value': {raw!r}"
        key, value = line.split("=", 1)
        section.setdefault(key.strip(), []).append(value.strip())
    return units


def one(unit: dict, section: str, key: str) -> str:
    values = unit.get(section, {}).get(key)
    assert values, f"[{section}] {key}= missing"
    return values[-1]


@pytest.mark.parametrize("name", sorted(DAEMONS))
def test_daemon_unit_has_required_keys(name):
    unit = parse_unit(DEPLOY / name)
    binary, config = DAEMONS[name]
    svc = unit["Service"]
    assert one(unit, "Service", "Type") == "notify"
    assert one(unit, "Service", "NotifyAccess") == "main"
    assert one(unit, "Service", "WatchdogSec").endswith("s")
    assert one(unit, "Service", "Restart") == "on-failure"
    assert "2" in one(unit, "Service", "RestartPreventExitStatus").split()
    assert one(unit, "Service", "KillSignal") == "SIGTERM"
    assert "HUP" in one(unit, "Service", "ExecReload")
    assert one(unit, "Service", "EnvironmentFile") == f"-/etc/default/{binary}"
    exec_start = svc["ExecStart"]
    assert len(exec_start) == 1
    argv = exec_start[0].split()
    assert Path(argv[0]).name == binary and argv[0].startswith("/")
    assert argv[1:3] == ["--config", config]
    assert "sys-subsystem-net-devices-vcan0.device" in one(unit, "Unit", "Requires").split()
    after = one(unit, "Unit", "After").split()
    assert "sys-subsystem-net-devices-vcan0.device" in after and "mrd-vcan.service" in after
    assert one(unit, "Install", "WantedBy") == "multi-user.target"
    # real-time settings on; the CPU is the site's choice (commented)
    assert one(unit, "Service", "CPUSchedulingPolicy") == "fifo"
    assert 1 <= int(one(unit, "Service", "CPUSchedulingPriority")) <= int(one(unit, "Service", "LimitRTPRIO"))
    assert one(unit, "Service", "LimitMEMLOCK") == "infinity"
    assert "#CPUAffinity=" in (DEPLOY / name).read_text()
    # the sandbox issue 18 asks for (systemd-analyze security scores the whole of it below)
    for key, value in (("NoNewPrivileges", "yes"), ("ProtectSystem", "strict"), ("ProtectHome", "yes"),
                       ("PrivateTmp", "yes"), ("MemoryDenyWriteExecute", "yes"), ("LockPersonality", "yes"),
                       ("RestrictAddressFamilies", "AF_CAN AF_UNIX AF_NETLINK"),
                       ("CapabilityBoundingSet", "CAP_SYS_NICE")):
        assert one(unit, "Service", key) == value, key
    assert svc["SystemCallFilter"][0] == "@system-service"
    assert one(unit, "Service", "ReadWritePaths") == f"/var/lib/{binary}"
    assert one(unit, "Service", "StateDirectory") == binary


def test_binaries_match_console_scripts():
    scripts = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]["scripts"]
    for binary, _ in DAEMONS.values():
        assert binary in scripts, f"{binary} is in a unit but not in [project.scripts]"


def test_vcan_oneshot_and_networkd_files():
    unit = parse_unit(DEPLOY / "mrd-vcan.service")
    assert one(unit, "Service", "Type") == "oneshot"
    assert one(unit, "Service", "RemainAfterExit") == "yes"
    starts = " ; ".join(unit["Service"]["ExecStart"])
    assert "ip link add dev vcan0 type vcan" in starts and "ip link set up dev vcan0" in starts
    netdev = configparser.ConfigParser(strict=False, interpolation=None)
    netdev.optionxform = str  # keep key case
    netdev.read(DEPLOY / "vcan0.netdev")
    assert dict(netdev["NetDev"]) == {"Name": "vcan0", "Kind": "vcan"}
    network = parse_unit(DEPLOY / "vcan0.network")
    assert one(network, "Match", "Name") == "vcan0"
    assert one(network, "Link", "RequiredForOnline") == "no"


def test_env_files_are_comment_only_or_key_value():
    for binary, _ in DAEMONS.values():
        for n, raw in enumerate((DEPLOY / f"{binary}.default").read_text().splitlines(), 1):
            line = raw.strip()
            assert not line or line.startswith("#") or "=" in line, f"{binary}.default:{n}"


@pytest.mark.skipif(shutil.which("systemd-analyze") is None,
                    reason="systemd-analyze not installed (Debian package 'systemd')")
def test_systemd_analyze_verify(tmp_path):
    stub_dir = tmp_path / "bin"
    stub_dir.mkdir()
    units = []
    for path in sorted(DEPLOY.glob("*.service")):
        text = path.read_text()
        for binary, _ in DAEMONS.values():
            stub = stub_dir / binary
            stub.write_text("#!/bin/sh\nexit 0\n")
            stub.chmod(0o755)
            text = text.replace(f"/opt/mrd/venv/bin/{binary}", str(stub))
        (tmp_path / path.name).write_text(text)
        units.append(str(tmp_path / path.name))
    r = subprocess.run(["systemd-analyze", "verify", "--man=no", *units], capture_output=True,
                       text=True, timeout=60, cwd=tmp_path)
    ours = [line for line in (r.stdout + r.stderr).splitlines() if ".service" in line]
    assert r.returncode == 0 and not ours, r.stdout + r.stderr


MAX_EXPOSURE = 3.0   # issue 18; the units were 8.3 EXPOSED before it


@pytest.mark.skipif(shutil.which("systemd-analyze") is None,
                    reason="systemd-analyze not installed (Debian package 'systemd')")
@pytest.mark.parametrize("name", sorted(DAEMONS))
def test_security_exposure_score(name, tmp_path, capsys):
    """`systemd-analyze security --offline=yes` of the shipped unit: exposure <= 3.0 (printed)."""
    import re

    (tmp_path / name).write_text((DEPLOY / name).read_text())
    r = subprocess.run(["systemd-analyze", "security", "--offline=yes", "--no-pager", name],
                       capture_output=True, text=True, timeout=60, cwd=tmp_path)
    m = re.search(r"Overall exposure level for \S+: (\d+\.\d+) (\w+)", r.stdout + r.stderr)
    if m is None and "offline" in r.stderr.lower():
        pytest.skip(f"this systemd-analyze has no --offline: {r.stderr.strip()[:200]}")
    assert m, r.stdout[-2000:] + r.stderr[-2000:]
    score = float(m.group(1))
    with capsys.disabled():
        print(f"\nsystemd-analyze security {name}: {score} {m.group(2)} (limit {MAX_EXPOSURE})")
    remaining = [ln.split()[1] for ln in r.stdout.splitlines() if ln.startswith("✗")]
    assert score <= MAX_EXPOSURE, f"{name}: exposure {score}; still open: {remaining}"


def _sandbox_prereqs() -> str | None:
    import ctypes.util
    if shutil.which("systemd-analyze") is None:
        return "systemd-analyze not installed (Debian package 'systemd')"
    if ctypes.util.find_library("seccomp") is None:
        return "libseccomp not installed (Debian package 'libseccomp2')"
    return None


@pytest.mark.netns
@pytest.mark.slow
@pytest.mark.skipif(_sandbox_prereqs() is not None, reason=str(_sandbox_prereqs()))
def test_daemons_run_under_their_units_restrictions(tmp_path):
    """Both daemons, each under its unit's seccomp filter (SystemCallFilter, RestrictAddressFamilies,
    MemoryDenyWriteExecute), NoNewPrivileges and capability bounding set (tests/_sandbox.py), run a
    lockstep bump over udp_multicast in a private namespace and still equal mrd-sim --quantize.
    AF_INET is added for the test bus, as the live-view drop-in would; on a rig the bus is AF_CAN."""
    import errno
    import sys

    from _pair import run_pair
    from test_two_process import sim_commands

    def wrap(unit):
        return [sys.executable, str(ROOT / "tests" / "_sandbox.py"), str(DEPLOY / unit), "--family", "AF_INET", "--"]

    # the sandbox really restricts: a packet socket and a W+X mapping are refused by the filter (EPERM),
    # a CAN socket is not (it opens, or fails with EAFNOSUPPORT from a kernel without CAN)
    probe = subprocess.run([*wrap("mrd-controller.service"), sys.executable, "-c",
                            "import socket, mmap\n"
                            "for f in (lambda: socket.socket(socket.AF_CAN, socket.SOCK_RAW, socket.CAN_RAW),\n"
                            "          lambda: socket.socket(socket.AF_PACKET, socket.SOCK_RAW),\n"
                            "          lambda: mmap.mmap(-1, 4096, prot=mmap.PROT_WRITE | mmap.PROT_EXEC)):\n"
                            "    try:\n        f(); print('ok')\n"
                            "    except OSError as e:\n        print(e.errno)\n"],
                           capture_output=True, text=True, timeout=60)
    assert probe.returncode == 0, probe.stderr
    can_result, packet, wx = probe.stdout.split()
    assert can_result in ("ok", str(errno.EAFNOSUPPORT)) and packet == wx == str(errno.EPERM), probe.stdout

    # the controller with its live view on (foxglove-sdk's server threads under the same filter), as with
    # the live-view drop-in of docs/daemon.md
    r = run_pair(tmp_path, "bump", "lockstep", 0.5, controller_wrap=wrap("mrd-controller.service"),
                 plant_wrap=wrap("mrd-plant.service"), controller_args=["--live-port", "8765"])
    assert "sandbox:" in r["controller_stderr"] and "sandbox:" in r["plant_stderr"]
    assert r["plant_rc"] == 0 and r["controller_rc"] == 0, r["controller_stderr"] + r["plant_stderr"]
    assert r["plant-summary"]["lockstep_timeouts"] == 0
    assert r["commands"] == sim_commands("bump", 0.5)
    assert r["controller-summary"]["counters"]["rejected"] == 0
    from mrd.log.reader import read_metadata
    live = read_metadata(tmp_path / "controller.mcap")["mrd.live"]
    assert live["errors"] == "0" and int(live["offered"]) > 0, live
