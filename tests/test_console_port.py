"""The console port: per-connection sessions, several TCP clients, idle timeout, bounded work,
one reply line per line, and no unguarded console on the network."""

import select
import socket
import subprocess
import sys

import pytest

from agent.ports import ConsoleSession
from agent.runtime.console_commands import ConsoleCommands
from agent.runtime.settings import with_setting
from drivers.address import AddressError, parse_address
from drivers.console import ConsolePort, frame, reachable_over_network
from tests.conftest import REPO
from tests.link_fakes import ManualClock, Replay
from tests.test_loop import make_loop

POLLS = 200  # polls a test waits for a reply at most (each waits up to 10 ms for bytes)


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.fixture
def agent(tmp_path):
    loop, _, _, _ = make_loop(tmp_path)
    loop.set_config(with_setting(loop.config, "console.token", "s3cret"))
    clock = ManualClock()
    commands = ConsoleCommands(loop, clock)
    return loop, commands, clock


def tcp_port(commands, clock, max_clients=2, idle_timeout_s=60.0):
    port = ConsolePort(f"tcpin:127.0.0.1:{free_port()}", commands.handle, clock, max_clients=max_clients,
                       idle_timeout_s=idle_timeout_s, guarded=True, counters=commands.counters)
    return port, port._server.getsockname()[1]


class Client:
    def __init__(self, port_number: int):
        self.sock = socket.create_connection(("127.0.0.1", port_number))
        self.received = b""

    def ask(self, port: ConsolePort, line: str) -> list[str]:
        """Send one line, poll the port until the reply's last line (OK or ERR) came."""
        self.sock.sendall(line.encode() + b"\n")
        return self.wait(port)

    def wait(self, port: ConsolePort) -> list[str]:
        for _ in range(POLLS):
            port.poll()
            if select.select([self.sock], [], [], 0.01)[0]:
                data = self.sock.recv(65536)
                self.received += data
                if not data:
                    break
            lines = self.received.decode().split("\r\n")
            for i, line in enumerate(lines[:-1]):
                if line == "OK" or line.startswith("ERR"):
                    self.received = "\r\n".join(lines[i + 1:]).encode()
                    return lines[: i + 1]
        raise AssertionError(f"no reply; got {self.received!r}")

    def closed(self, port: ConsolePort) -> bool:
        for _ in range(POLLS):
            port.poll()
            if select.select([self.sock], [], [], 0.01)[0]:
                data = self.sock.recv(65536)
                if not data:
                    return True
                self.received += data
        return False


def test_auth_ends_with_its_tcp_connection(agent):
    _, commands, clock = agent
    port, number = tcp_port(commands, clock)
    a = Client(number)
    assert a.ask(port, "auth s3cret") == ["OK"] and a.ask(port, "reset") == ["OK"]
    a.sock.close()
    b = Client(number)
    assert b.ask(port, "reset") == ["ERR authentication needed: auth TOKEN"]
    assert b.ask(port, "forget 1")[-1].startswith("ERR authentication needed")
    port.close()


def test_several_clients_at_once_and_one_too_many_is_told(agent):
    _, commands, clock = agent
    port, number = tcp_port(commands, clock, max_clients=3)
    clients = [Client(number) for _ in range(3)]
    for _ in clients:  # all connected before anyone asks: nobody blocks the others
        port.poll()
    extra = Client(number)
    assert extra.wait(port)[0].startswith("ERR too many console clients (3)") and extra.closed(port)
    for c in reversed(clients):
        assert c.ask(port, "version")[-1] == "OK"
    assert commands.counters.connections == 3 and commands.counters.refused_clients == 1
    port.close()


def test_an_idle_client_is_closed_and_frees_its_place(agent):
    _, commands, clock = agent
    port, number = tcp_port(commands, clock, max_clients=1, idle_timeout_s=30.0)
    idle = Client(number)
    port.poll()
    assert idle.ask(port, "status")[-1] == "OK"
    clock.advance_s(29.0)
    port.poll()
    assert len(port.connections) == 1
    clock.advance_s(2.0)
    assert idle.wait(port) == ["ERR no command for 30 s; closing"] and idle.closed(port)
    assert Client(number).ask(port, "version")[-1] == "OK"
    assert commands.counters.idle_closed == 1
    port.close()


def test_an_idle_serial_session_ends(agent):
    _, commands, clock = agent
    line = Replay()
    port = ConsolePort("/dev/ttyUSB0", commands.handle, clock, max_clients=1, idle_timeout_s=30.0,
                       guarded=True, counters=commands.counters, opener=lambda: line)
    line.feed(b"auth s3cret\n")
    port.poll()
    clock.advance_s(31.0)
    port.poll()
    line.feed(b"reset\n")
    port.poll()
    assert line.written == b"OK\r\nERR authentication needed: auth TOKEN\r\n"
    assert commands.counters.idle_closed == 1


def test_a_poll_answers_one_line_per_connection(agent):
    _, commands, clock = agent
    line = Replay(b"version\n" * 5)
    port = ConsolePort("loop://", commands.handle, clock, max_clients=1, idle_timeout_s=30.0, guarded=True,
                       opener=lambda: line)
    port.poll()
    assert line.written.count(b"OK\r\n") == 1
    for _ in range(4):
        port.poll()
    assert line.written.count(b"OK\r\n") == 5


def test_a_client_that_does_not_read_is_not_read(agent):
    _, commands, clock = agent
    port, number = tcp_port(commands, clock, max_clients=1)
    flood = Client(number)
    flood.sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4096)
    port.poll()
    port.connections[0].stream.sock.setsockopt(socket.SOL_SOCKET, socket.SO_SNDBUF, 4096)
    help_bytes = len(frame(commands.handle("help", ConsoleSession())))
    flood.sock.setblocking(False)
    sent = 0
    try:
        while sent < 10_000:
            sent += flood.sock.send(b"help\n" * 100) // 5
    except BlockingIOError:
        pass
    for _ in range(2000):
        port.poll()
    assert commands.counters.lines < 2000 and commands.counters.lines < sent
    assert len(port.connections[0].stream.pending) <= help_bytes
    port.close()


def test_a_reply_line_stays_one_line():
    assert frame(["env 3 kit\nchen\r\x1b[2J", "OK"]) == b"env 3 kit\\nchen\\r\\x1b[2J\r\nOK\r\n"
    assert frame(["küche", "OK"]) == "küche\r\nOK\r\n".encode()


def test_a_stored_name_with_a_line_break_cannot_break_the_protocol(agent):
    """A database written before names were checked may hold one."""
    loop, commands, clock = agent
    loop.db._conn.execute("INSERT INTO environments (name, created, source, robot, metadata, revision) "
                          "VALUES ('evil\nOK', '', 'learned', 'aibo', '{}', 1)")
    line = Replay(b"envs\n")
    port = ConsolePort("pty", commands.handle, clock, max_clients=1, idle_timeout_s=30.0, guarded=True,
                       opener=lambda: line)
    port.poll()
    assert line.written.decode().split("\r\n") == ["1 evil\\nOK 0 learned", "OK", ""]


@pytest.mark.parametrize(("address", "networked"), [
    ("tcpin:127.0.0.1:5770", False), ("tcpin:localhost:5770", False), ("tcpin:127.1.2.3:5770", False),
    ("pty", False), ("/dev/ttyUSB0:115200", False), ("loop://", False),
    ("tcpin:0.0.0.0:5770", True), ("tcpin:192.168.1.5:5770", True), ("tcpin:robot.local:5770", True),
    ("udpin:0.0.0.0:5770", True), ("tcp:10.0.0.1:5770", True), ("socket://10.0.0.1:5770", True),
])
def test_which_consoles_are_reachable_over_the_network(address, networked):
    assert reachable_over_network(parse_address(address)) is networked


def test_a_network_console_needs_a_token(agent):
    _, commands, clock = agent
    with pytest.raises(AddressError, match=r"set console\.token"):
        ConsolePort(f"tcpin:0.0.0.0:{free_port()}", commands.handle, clock, max_clients=1,
                    idle_timeout_s=1.0, guarded=False)
    ConsolePort(f"tcpin:0.0.0.0:{free_port()}", commands.handle, clock, max_clients=1, idle_timeout_s=1.0,
                guarded=True).close()
    ConsolePort(f"tcpin:127.0.0.1:{free_port()}", commands.handle, clock, max_clients=1, idle_timeout_s=1.0,
                guarded=False).close()


@pytest.mark.parametrize("address", ["udpin:127.0.0.1:5770", "udpout:127.0.0.1:5770"])
def test_a_console_needs_connections(agent, address):
    """UDP would share one session among every sender."""
    _, commands, clock = agent
    with pytest.raises(AddressError, match="UDP has no connections"):
        ConsolePort(address, commands.handle, clock, max_clients=1, idle_timeout_s=1.0, guarded=True)


def envid(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "agent", *args], cwd=REPO, capture_output=True, text=True,
                          timeout=60)


def test_run_refuses_an_unguarded_network_console(tmp_path):
    out = envid("run", "--link", "loop://", "--db", str(tmp_path / "envs.db"),
                "--console", f"tcpin:0.0.0.0:{free_port()}", "--duration-s", "1")
    assert out.returncode == 2 and "set console.token" in out.stderr and out.stderr.count("\n") == 1


def test_run_refuses_a_learn_name_that_is_not_one_printable_line(tmp_path):
    out = envid("run", "--link", "loop://", "--db", str(tmp_path / "envs.db"), "--learn-name", "a\nb",
                "--duration-s", "1")
    assert out.returncode == 2 and "--learn-name" in out.stderr and not (tmp_path / "envs.db").exists()
