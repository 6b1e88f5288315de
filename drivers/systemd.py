"""sd_notify: readiness and watchdog pings to systemd; a no-op when not run by systemd.

systemd passes the address of its notification socket in $NOTIFY_SOCKET (a path, or an
abstract socket when it starts with '@'); each notification is one datagram of KEY=VALUE lines.
"""

from __future__ import annotations

import os
import socket


class SystemdNotifier:
    """Send notifications to systemd; silently does nothing without $NOTIFY_SOCKET."""

    def __init__(self, environ: dict[str, str] | None = None):
        address = (environ if environ is not None else os.environ).get("NOTIFY_SOCKET", "")
        if address.startswith("@"):
            address = "\0" + address[1:]
        self.address = address or None
        self.sent = 0
        self.failed = 0

    def __call__(self, state: str) -> None:
        if self.address is None:
            return
        try:
            with socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM) as sock:
                sock.sendto(state.encode("utf-8"), self.address)
            self.sent += 1
        except OSError:
            # systemd went away or the socket is not ours: a watchdog ping must never stop the loop.
            self.failed += 1
