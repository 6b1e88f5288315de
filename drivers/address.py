"""Link addresses: parse the text a user gives, and open the transport it names.

    /dev/ttyUSB0:115200   serial device with baud rate (default 115200)
    pty                   a new pseudo-terminal; the peer opens its slave path
    udpin:HOST:PORT       listen for UDP datagrams, answer the last sender
    udpout:HOST:PORT      send UDP datagrams to HOST:PORT
    tcp:HOST:PORT         connect to a TCP server
    tcpin:HOST:PORT       listen for one TCP client
    loop://, socket://HOST:PORT, spy://…, rfc2217://…   pyserial URLs
"""

from __future__ import annotations

import re
from dataclasses import dataclass

import serial

from agent.errors import EnvidError
from drivers.transport import PtyTransport, SerialTransport, TcpTransport, Transport, UdpTransport

DEFAULT_BAUD = 115200
NETWORK_KINDS = ("udpin", "udpout", "tcp", "tcpin")


class AddressError(EnvidError):
    """A link address that cannot be parsed or opened."""


@dataclass(frozen=True)
class Address:
    """kind: "serial", "url", "pty" or one of NETWORK_KINDS; `target` the path, URL or host."""

    kind: str
    target: str = ""
    port: int = 0
    baud: int = DEFAULT_BAUD

    def __str__(self) -> str:
        if self.kind in NETWORK_KINDS:
            return f"{self.kind}:{self.target}:{self.port}"
        if self.kind == "serial":
            return f"{self.target}:{self.baud}"
        return self.target or self.kind


def parse_address(text: str) -> Address:
    """Parse a link address (see the module docstring); raises AddressError."""
    text = text.strip()
    if text == "pty":
        return Address("pty")
    if "://" in text:
        return Address("url", text)
    kind, _, rest = text.partition(":")
    if kind in NETWORK_KINDS:
        host, sep, port = rest.rpartition(":")
        if not sep or not host or not port.isdigit() or not 0 < int(port) < 65536:
            raise AddressError(f"bad link address {text!r}: expected {kind}:HOST:PORT with PORT in 1..65535")
        return Address(kind, host, int(port))
    match = re.fullmatch(r"(?P<path>[^:]+)(?::(?P<baud>[^:]*))?", text)
    if not match or not (match["path"].startswith("/") or re.fullmatch(r"COM\d+", match["path"])):
        raise AddressError(
            f"unknown link address {text!r}: expected /dev/DEVICE[:BAUD], pty, udpin:HOST:PORT, "
            "udpout:HOST:PORT, tcp:HOST:PORT, tcpin:HOST:PORT or a pyserial URL such as loop://")
    baud_text = match["baud"]
    if baud_text is None:
        return Address("serial", match["path"])
    if not baud_text.isdigit() or int(baud_text) not in serial.Serial.BAUDRATES:
        raise AddressError(f"bad baud rate {baud_text!r} in {text!r}: expected one of "
                           f"{', '.join(str(b) for b in serial.Serial.BAUDRATES if b >= 9600)}")
    return Address("serial", match["path"], baud=int(baud_text))


def open_transport(address: Address) -> Transport:
    """Open the transport an address names; raises AddressError (missing device, bad URL, …)."""
    if address.kind == "pty":
        return PtyTransport()
    if address.kind in ("udpin", "udpout"):
        return UdpTransport(address.target, address.port, listen=address.kind == "udpin")
    if address.kind in ("tcp", "tcpin"):
        return TcpTransport(address.target, address.port, listen=address.kind == "tcpin")
    try:
        if address.kind == "url":
            port = serial.serial_for_url(address.target, baudrate=address.baud, timeout=0)
        else:
            port = serial.Serial(address.target, baudrate=address.baud, timeout=0)
    except (serial.SerialException, ValueError, OSError) as exc:
        raise AddressError(f"cannot open link {address}: {exc}") from exc
    return SerialTransport(port, str(address))
