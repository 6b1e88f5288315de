"""Opening links: address forms, and one clear EnvidError for every bad input."""

from __future__ import annotations

import pytest

from agent.errors import EnvidError
from drivers.address import Address, AddressError, parse_address
from drivers.link import load_signing_key, open_link


@pytest.mark.parametrize("text, expected", [
    ("/dev/ttyUSB0:115200", Address("serial", "/dev/ttyUSB0", baud=115200)),
    ("/dev/ttyACM1:921600", Address("serial", "/dev/ttyACM1", baud=921600)),
    ("/dev/ttyS0", Address("serial", "/dev/ttyS0", baud=115200)),
    ("COM3:57600", Address("serial", "COM3", baud=57600)),
    ("./robot", Address("serial", "./robot", baud=115200)),  # a pty symlink beside the user
    ("../dev/robot:57600", Address("serial", "../dev/robot", baud=57600)),
    ("pty", Address("pty")),
    ("udpin:0.0.0.0:14550", Address("udpin", "0.0.0.0", 14550)),
    ("udpout:127.0.0.1:14551", Address("udpout", "127.0.0.1", 14551)),
    ("tcp:localhost:5760", Address("tcp", "localhost", 5760)),
    ("tcpin:127.0.0.1:5761", Address("tcpin", "127.0.0.1", 5761)),
    ("loop://", Address("url", "loop://")),
    ("socket://localhost:7777", Address("url", "socket://localhost:7777")),
    ("udpbcast:192.168.1.255:14550", Address("udpbcast", "192.168.1.255", 14550)),
])
def test_address_forms(text, expected):
    assert parse_address(text) == expected


@pytest.mark.parametrize("alias, canonical", [
    ("/dev/ttyUSB0,57600", "/dev/ttyUSB0:57600"),  # MAVProxy's --master=DEV,BAUD
    ("COM3,57600", "COM3:57600"),
    ("udp:0.0.0.0:14550", "udpin:0.0.0.0:14550"),  # mavutil's udp: listens
    ("127.0.0.1:14550", "udpin:127.0.0.1:14550"),  # mavutil's bare HOST:PORT is listening UDP
    ("localhost:14550", "udpin:localhost:14550"),
])
def test_other_tools_spellings_are_aliases_of_one_canonical_form(alias, canonical):
    assert parse_address(alias) == parse_address(canonical)
    assert str(parse_address(alias)) == canonical


def test_udpbcast_broadcasts_until_a_peer_answers_then_replies_to_it():
    import socket

    from drivers.address import open_transport

    peer = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    peer.bind(("127.0.0.1", 0))
    peer.settimeout(2.0)
    port = peer.getsockname()[1]
    transport = open_transport(parse_address(f"udpbcast:127.0.0.1:{port}"))
    try:
        assert transport.sock.getsockopt(socket.SOL_SOCKET, socket.SO_BROADCAST)
        transport.write(b"hello")
        data, sender = peer.recvfrom(100)
        assert data == b"hello"
        replier = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        replier.bind(("127.0.0.1", 0))
        replier.settimeout(2.0)
        replier.sendto(b"ack", sender)
        assert transport.read(2.0) == b"ack"
        transport.write(b"to you")  # now to the peer that answered, no longer to the broadcast address
        assert replier.recvfrom(100)[0] == b"to you"
        replier.close()
    finally:
        transport.close()
        peer.close()


@pytest.mark.parametrize("text, says", [
    ("bluetooth", "unknown link address"),
    ("ttyUSB0:115200", "unknown link address"),
    ("udpin:14550", "udpin:HOST:PORT"),
    ("tcp:host:99999", "PORT in 1..65535"),
    ("tcpin:host:", "tcpin:HOST:PORT"),
    ("/dev/ttyUSB0:fast", "bad baud rate"),
    ("/dev/ttyUSB0:123456", "bad baud rate"),
    ("/dev/ttyUSB0,fast", "bad baud rate"),
    ("udp:14550", "udpin:HOST:PORT"),
    ("socket://localhost", "expected socket://HOST:PORT"),
    ("socket://", "expected socket://HOST:PORT"),
    ("rfc2217://host:0", "expected rfc2217://HOST:PORT"),
])
def test_bad_addresses_name_the_problem(text, says):
    with pytest.raises(AddressError, match=says):
        parse_address(text)


@pytest.mark.parametrize("text, says", [
    ("/dev/no-such-device-here:115200", "cannot open link /dev/no-such-device-here:115200"),
    ("nosuchscheme://x", "cannot open link nosuchscheme://x"),
    ("tcp:127.0.0.1:1", "cannot open tcp:127.0.0.1:1"),
    ("udpin:256.1.1.1:5000", "cannot open udpin:256.1.1.1:5000"),
])
def test_opening_fails_with_one_envid_error(text, says):
    with pytest.raises(EnvidError, match=says):
        open_link(text)


def test_signing_key_files(tmp_path):
    raw = tmp_path / "raw.key"
    raw.write_bytes(bytes(range(32)))
    hexed = tmp_path / "hex.key"
    hexed.write_text(bytes(range(32)).hex() + "\n")
    assert load_signing_key(raw) == load_signing_key(hexed) == bytes(range(32))
    short = tmp_path / "short.key"
    short.write_text("secret")
    with pytest.raises(EnvidError, match="expected 32 raw bytes or 64 hex digits"):
        load_signing_key(short)
    with pytest.raises(EnvidError, match="cannot read signing key file"):
        open_link("loop://", signing_key=tmp_path / "missing.key")
    unreadable = tmp_path / "dir.key"
    unreadable.mkdir()
    with pytest.raises(EnvidError, match="cannot read signing key file"):
        load_signing_key(unreadable)


@pytest.mark.parametrize("args, says", [
    (["--link", "bogus"], "unknown link address 'bogus'"),
    (["--link", "/dev/no-such-device-here:115200"], "cannot open link /dev/no-such-device-here"),
    (["--link", "/dev/ttyUSB0:12"], "bad baud rate '12'"),
    (["--link", "loop://", "--signing-key", "no-such.key"], "cannot read signing key file no-such.key"),
])
def test_the_command_line_prints_one_line_and_exits_2(args, says, tmp_path):
    import subprocess
    import sys

    from tests.conftest import REPO

    result = subprocess.run([sys.executable, "-m", "agent", "run", "--db", str(tmp_path / "e.db"), *args],
                            cwd=REPO, capture_output=True, text=True, timeout=60)
    assert result.returncode == 2
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and says in lines[0]
