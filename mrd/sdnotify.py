"""The sd_notify(3) protocol without libsystemd: newline-separated ``KEY=VALUE`` datagrams sent to
the AF_UNIX socket named by ``$NOTIFY_SOCKET``.

Contract:
- ``Notifier.from_env()`` returns a working notifier under a ``Type=notify`` unit and a no-op one
  otherwise (NOTIFY_SOCKET unset, empty, or in a form this module does not speak, e.g. vsock).
- Sends are non-blocking and never raise: a failed send (socket gone, queue full) is counted in
  ``failures`` and the call returns False. A send is one ``sendto`` on a socket created once, a few
  microseconds: safe to call from the 1 kHz loop, though the daemon should ping the watchdog only
  every ``watchdog_interval_ns`` (``watchdog_if_due`` does that bookkeeping).
- ``watchdog_interval_ns`` is half of ``$WATCHDOG_USEC`` (as sd_watchdog_enabled(3) advises), or
  None when there is no watchdog or ``$WATCHDOG_PID`` names another process.
"""
from __future__ import annotations

import os
import socket
from typing import Mapping

__all__ = ["Notifier"]


class Notifier:
    """Sends sd_notify messages to one socket address (None: every call is a cheap no-op)."""

    def __init__(self, address: str | None, watchdog_usec: int | None = None) -> None:
        """``address``: a filesystem path ("/run/systemd/notify") or an abstract name ("@name").
        ``watchdog_usec``: the unit's WatchdogSec in microseconds, or None for no watchdog (also
        None in effect when there is no usable address: nobody to ping)."""
        self.address = address
        self._sockaddr: str | bytes | None = None
        if address:
            if address.startswith("@"):
                self._sockaddr = "\0" + address[1:]
            elif address.startswith("/"):
                self._sockaddr = address
        self.watchdog_interval_ns: int | None = (
            watchdog_usec * 1000 // 2
            if watchdog_usec and watchdog_usec > 0 and self._sockaddr is not None else None)
        self._sock: socket.socket | None = None
        self._next_watchdog_ns: int | None = None
        self.sent = 0
        self.failures = 0
        self.last_error: str | None = None

    @classmethod
    def from_env(cls, env: Mapping[str, str] | None = None, pid: int | None = None,
                 unset_environment: bool = False) -> "Notifier":
        """Build from NOTIFY_SOCKET, WATCHDOG_USEC and WATCHDOG_PID (``env`` defaults to os.environ,
        ``pid`` to os.getpid()). With ``unset_environment`` the three variables are removed from
        os.environ so that child processes do not talk to systemd as if they were the service."""
        environ = os.environ if env is None else env
        address = environ.get("NOTIFY_SOCKET") or None
        usec: int | None = None
        try:
            usec = int(environ.get("WATCHDOG_USEC", ""))
        except ValueError:
            usec = None
        wpid = environ.get("WATCHDOG_PID")
        if wpid is not None:
            try:
                if int(wpid) != (os.getpid() if pid is None else pid):
                    usec = None
            except ValueError:
                usec = None
        if unset_environment and env is None:
            for var in ("NOTIFY_SOCKET", "WATCHDOG_USEC", "WATCHDOG_PID"):
                os.environ.pop(var, None)
        return cls(address, usec)

    @property
    def enabled(self) -> bool:
        """True when messages are actually sent somewhere."""
        return self._sockaddr is not None

    def notify(self, **fields: object) -> bool:
        """Send one datagram ``K1=V1\\nK2=V2`` in the given order; True if it was sent.
        Values: True -> "1", others str(); a newline in a value is replaced by a space."""
        if self._sockaddr is None:
            return False
        parts = []
        for k, v in fields.items():
            val = "1" if v is True else str(v)
            parts.append(f"{k}={val.replace(chr(10), ' ')}")
        return self._send("\n".join(parts).encode("utf-8"))

    def ready(self, status: str | None = None) -> bool:
        """READY=1 (optionally with STATUS=): start-up is complete, systemd may start dependants."""
        return self.notify(READY=1) if status is None else self.notify(READY=1, STATUS=status)

    def status(self, text: str) -> bool:
        """STATUS=<text>: the one-line state shown by ``systemctl status``."""
        return self.notify(STATUS=text)

    def watchdog(self) -> bool:
        """WATCHDOG=1: the service is alive; send at least every ``watchdog_interval_ns``."""
        return self.notify(WATCHDOG=1)

    def watchdog_if_due(self, now_ns: int) -> bool:
        """Send WATCHDOG=1 if no ping was sent in the last ``watchdog_interval_ns`` before ``now_ns``
        (any monotonic nanosecond clock). Costs one comparison when not due; True when sent."""
        if self.watchdog_interval_ns is None or self._sockaddr is None:
            return False
        if self._next_watchdog_ns is not None and now_ns < self._next_watchdog_ns:
            return False
        self._next_watchdog_ns = now_ns + self.watchdog_interval_ns
        return self.watchdog()

    def stopping(self) -> bool:
        """STOPPING=1: a graceful shutdown has begun."""
        return self.notify(STOPPING=1)

    def close(self) -> None:
        if self._sock is not None:
            self._sock.close()
            self._sock = None

    def _send(self, payload: bytes) -> bool:
        try:
            if self._sock is None:
                self._sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM | socket.SOCK_CLOEXEC)
                self._sock.setblocking(False)
            self._sock.sendto(payload, self._sockaddr)  # type: ignore[arg-type]
        except OSError as e:
            self.failures += 1
            self.last_error = f"{type(e).__name__}: {e}"
            return False
        self.sent += 1
        return True

    def __repr__(self) -> str:
        return (f"Notifier(address={self.address!r}, watchdog_interval_ns={self.watchdog_interval_ns}, "
                f"sent={self.sent}, failures={self.failures})")
