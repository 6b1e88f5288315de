"""Link addresses: parse the text a user gives, and open the transport it names.

    /dev/ttyUSB0:115200   serial device with baud rate (default 115200); a relative path
                          starting ./ or ../ too (e.g. the emulator's --pty-symlink ./robot)
    pty                   a new pseudo-terminal; the peer opens its slave path
    udpin:HOST:PORT       listen for UDP datagrams, answer the last sender
    udpout:HOST:PORT      send UDP datagrams to HOST:PORT
    udpbcast:HOST:PORT    send UDP datagrams to the broadcast address HOST, then answer the
                          first peer that writes
    tcp:HOST:PORT         connect to a TCP server
    tcpin:HOST:PORT       listen for one TCP client
    loop://, socket://HOST:PORT, spy://…, rfc2217://…   pyserial URLs (socket:// is a TCP client,
                          as tcp: is)

Aliases, so that an address written for pymavlink's mavutil or for MAVProxy works unchanged
(each is parsed to the canonical form above, which is what `str(Address)` prints):

    /dev/ttyUSB0,57600    MAVProxy's serial device and baud (`--master=DEV,BAUD`)
    udp:HOST:PORT         mavutil's listening UDP: udpin
    HOST:PORT             mavutil reads an address with a colon and no scheme as listening UDP:
                          udpin (a path that starts with / stays a serial device)
"""

from __future__ import annotations

import re
from dataclasses import dataclass

import serial

from agent.errors import EnvidError
from drivers.transport import PtyTransport, SerialTransport, TcpTransport, Transport, UdpTransport

DEFAULT_BAUD = 115200
NETWORK_KINDS = ("udpin", "udpout", "udpbcast", "tcp", "tcpin")
# Other tools' spellings of a network address's kind: mavutil's `udp:` listens.
_KIND_ALIASES = {"udp": "udpin"}
# pyserial URL schemes that need HOST:PORT (pyserial itself fails on a missing port with a type error).
_HOST_PORT_SCHEMES = ("socket", "rfc2217")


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
        return _url(text)
    kind, _, rest = text.partition(":")
    kind = _KIND_ALIASES.get(kind, kind)
    if kind in NETWORK_KINDS:
        return _network(kind, rest, text)
    bare = _host_port(text)
    if bare and re.fullmatch(r"[A-Za-z0-9.\-]+", bare[0]) and not re.fullmatch(r"COM\d+", bare[0]):
        return Address("udpin", *bare)  # mavutil's bare HOST:PORT
    match = re.fullmatch(r"(?P<path>[^:,]+)(?:[:,](?P<baud>[^:,]*))?", text)
    if not match or not (match["path"].startswith(("/", "./", "../")) or re.fullmatch(r"COM\d+", match["path"])):
        raise AddressError(
            f"unknown link address {text!r}: expected /dev/DEVICE[:BAUD], pty, udpin:HOST:PORT, "
            "udpout:HOST:PORT, udpbcast:HOST:PORT, tcp:HOST:PORT, tcpin:HOST:PORT or a pyserial URL "
            "such as loop://")
    baud_text = match["baud"]
    if baud_text is None:
        return Address("serial", match["path"])
    if not baud_text.isdigit() or int(baud_text) not in serial.Serial.BAUDRATES:
        raise AddressError(f"bad baud rate {baud_text!r} in {text!r}: expected one of "
                           f"{', '.join(str(b) for b in serial.Serial.BAUDRATES if b >= 9600)}")
    return Address("serial", match["path"], baud=int(baud_text))


def _host_port(text: str) -> tuple[str, int] | None:
    """(host, port) of `HOST:PORT` with PORT in 1..65535; None if it is not that."""
    host, sep, port = text.rpartition(":")
    if not sep or not host or not port.isdigit() or not 0 < int(port) < 65536:
        return None
    return host, int(port)


def _network(kind: str, host_port: str, text: str) -> Address:
    parsed = _host_port(host_port)
    if parsed is None:
        raise AddressError(f"bad link address {text!r}: expected {kind}:HOST:PORT with PORT in 1..65535")
    return Address(kind, *parsed)


def _url(text: str) -> Address:
    """A pyserial URL; the schemes that need a host and port are checked here, with a clear message."""
    scheme, _, rest = text.partition("://")
    if scheme in _HOST_PORT_SCHEMES and _host_port(rest.split("?", 1)[0]) is None:
        raise AddressError(f"bad link address {text!r}: expected {scheme}://HOST:PORT with PORT in 1..65535")
    return Address("url", text)


def open_transport(address: Address) -> Transport:
    """Open the transport an address names; raises AddressError (missing device, bad URL, …)."""
    if address.kind == "pty":
        return PtyTransport()
    if address.kind in ("udpin", "udpout", "udpbcast"):
        return UdpTransport(address.target, address.port, listen=address.kind == "udpin",
                            broadcast=address.kind == "udpbcast")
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
