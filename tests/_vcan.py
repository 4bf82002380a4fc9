"""Detection and set-up helpers for tests that need a real SocketCAN stack (marker ``vcan``).

Contract:
- :func:`socketcan_reason` returns ``None`` when this kernel has SocketCAN (``AF_CAN`` raw sockets),
  otherwise a one-line reason naming what is missing (e.g. errno 97 on this workplace's hosts).
- :func:`vcan_reason` does the same for a usable, up, virtual CAN interface (default ``vcan0``).
- :func:`admin_reason` says whether this process may create/delete its own vcan interfaces and change
  their link state and qdisc (needs CAP_NET_ADMIN, ``ip``, ``tc`` and the ``vcan`` module). Tests that
  take a link down or install a qdisc only ever do it on a private interface they created
  (:class:`PrivateVcan`), never on a shared ``vcan0`` that a developer's daemons may be using.

Run as a script (``python tests/_vcan.py``) it prints the verdict for ``vcan0`` and exits 0 when the
vcan suite can run on this host, 1 otherwise; ``tests/vm/run_vcan_suite.sh`` uses that.
"""

from __future__ import annotations

import errno
import os
import secrets
import shutil
import socket
import subprocess
import sys

DEFAULT_CHANNEL = "vcan0"
ARPHRD_CAN = 280  # /sys/class/net/<if>/type of a CAN (or vcan) device
IFF_UP = 0x1


def socketcan_reason() -> str | None:
    """None when raw CAN sockets can be created here, else why not."""
    if not sys.platform.startswith("linux"):
        return f"SocketCAN needs Linux (this is {sys.platform})"
    if not hasattr(socket, "AF_CAN"):
        return "this Python was built without socket.AF_CAN"
    try:
        s = socket.socket(socket.AF_CAN, socket.SOCK_RAW, socket.CAN_RAW)
    except OSError as exc:
        name = errno.errorcode.get(exc.errno or 0, "?")
        return (f"kernel has no SocketCAN: socket(AF_CAN) failed with errno {exc.errno} ({name}); "
                "run tests/vm/run_vcan_suite.sh to use a VM")
    s.close()
    return None


def _sysfs(channel: str, leaf: str) -> str | None:
    try:
        with open(f"/sys/class/net/{channel}/{leaf}", encoding="ascii") as f:
            return f.read().strip()
    except OSError:
        return None


def vcan_reason(channel: str = DEFAULT_CHANNEL) -> str | None:
    """None when ``channel`` is an up CAN interface that a raw socket can bind, else why not."""
    reason = socketcan_reason()
    if reason:
        return reason
    if _sysfs(channel, "type") is None:
        return (f"no interface {channel}: create it with `modprobe vcan; ip link add dev {channel} type vcan; "
                f"ip link set up {channel}` or run tests/vm/run_vcan_suite.sh")
    if _sysfs(channel, "type") != str(ARPHRD_CAN):
        return f"{channel} is not a CAN interface (type {_sysfs(channel, 'type')})"
    flags = int(_sysfs(channel, "flags") or "0", 16)
    if not flags & IFF_UP:
        return f"{channel} exists but is down: `ip link set up {channel}`"
    s = socket.socket(socket.AF_CAN, socket.SOCK_RAW, socket.CAN_RAW)
    try:
        s.bind((channel,))
    except OSError as exc:
        return f"cannot bind a raw CAN socket to {channel}: {exc}"
    finally:
        s.close()
    return None


def _run(*argv: str) -> subprocess.CompletedProcess:
    return subprocess.run(argv, capture_output=True, text=True, timeout=30)


def admin_reason() -> str | None:
    """None when this process can create a private vcan interface and change its link and qdisc."""
    reason = socketcan_reason()
    if reason:
        return reason
    for tool in ("ip", "tc"):
        if shutil.which(tool) is None:
            return f"`{tool}` (iproute2) not found"
    try:
        probe = PrivateVcan()
    except RuntimeError as exc:
        return str(exc)
    probe.close()
    return None


class PrivateVcan:
    """A vcan interface of our own (random name ``mrdt<hex>``), up on creation, deleted by close().

    Safe to take down, re-qdisc or delete: nothing but the test uses it.
    """

    def __init__(self) -> None:
        self.name = "mrdt" + secrets.token_hex(4)  # IFNAMSIZ is 16 incl. NUL
        if shutil.which("modprobe"):
            _run("modprobe", "vcan")  # may already be loaded or built in; the add below is the test
        r = _run("ip", "link", "add", "dev", self.name, "type", "vcan")
        if r.returncode != 0:
            raise RuntimeError(f"cannot create a vcan interface (need root/CAP_NET_ADMIN and vcan.ko): "
                               f"`ip link add type vcan` said: {r.stderr.strip()}")
        self.ip("link", "set", "up", self.name)

    def ip(self, *args: str) -> None:
        """Run ``ip ARGS``; raise with its stderr on failure."""
        r = _run("ip", *args)
        if r.returncode != 0:
            raise RuntimeError(f"ip {' '.join(args)}: {r.stderr.strip()}")

    def tc(self, *args: str) -> None:
        """Run ``tc ARGS``; raise with its stderr on failure."""
        r = _run("tc", *args)
        if r.returncode != 0:
            raise RuntimeError(f"tc {' '.join(args)}: {r.stderr.strip()}")

    def set_up(self, up: bool) -> None:
        self.ip("link", "set", self.name, "up" if up else "down")

    def close(self) -> None:
        _run("ip", "link", "del", "dev", self.name)  # fine if the test already deleted it

    def __enter__(self) -> "PrivateVcan":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def main() -> int:
    channel = sys.argv[1] if len(sys.argv) > 1 else DEFAULT_CHANNEL
    reason = vcan_reason(channel)
    if reason:
        print(f"vcan: not usable on this host: {reason}")
        return 1
    admin = admin_reason()
    print(f"vcan: {channel} usable on this host"
          + ("" if admin is None else f" (link/qdisc tests will skip: {admin})"))
    return 0


if __name__ == "__main__":
    sys.exit(main())
