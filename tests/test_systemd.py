import socket

from drivers.systemd import SystemdNotifier


def test_notifications_reach_the_socket(tmp_path):
    path = str(tmp_path / "notify.sock")
    with socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM) as server:
        server.bind(path)
        server.settimeout(2.0)
        notify = SystemdNotifier({"NOTIFY_SOCKET": path})
        notify("READY=1")
        notify("WATCHDOG=1")
        assert server.recv(64) == b"READY=1" and server.recv(64) == b"WATCHDOG=1"
    assert notify.sent == 2


def test_without_systemd_it_does_nothing_and_a_dead_socket_is_counted(tmp_path):
    SystemdNotifier({})("READY=1")
    notify = SystemdNotifier({"NOTIFY_SOCKET": str(tmp_path / "gone.sock")})
    notify("WATCHDOG=1")
    assert notify.failed == 1 and notify.sent == 0
