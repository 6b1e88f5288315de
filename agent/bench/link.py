"""Bench group `link`: the receive path's decode rate, and camera frames over a serial-speed pty.

decode_msgs_per_s: mixed robot messages (odometry, head, observations, heartbeats) through
    AgentLink.receive (framing, CRC, typed translation), fed in 4 KiB reads; wall time.
decode_cpu_msgs_per_s, parse_buffer_cpu_msgs_per_s: the same byte stream through
    AgentLink.receive and through pymavlink's own `MAVLink.parse_buffer` (framing, CRC,
    message objects; no typed translation), CPU time; decode_vs_parse_buffer is their ratio (≥ 1:
    the agent's receive path keeps up with pymavlink's bare parser). Each is the best of REPEATS
    rounds that run the two in turn, wall and CPU time read around the same call, so that a burst
    of load on a shared machine falls on both alike rather than on whichever ran at the time.
camera_decode_cpu_msgs_per_s, camera_parse_buffer_cpu_msgs_per_s, camera_decode_vs_parse_buffer:
    the same, on a stream of camera frames by image transfer (a stamp, a handshake and the
    chunks of a 9 kB JPEG-sized payload each, as a 640×480 rover frame): the bulk of a camera
    robot's bytes, reassembled into frames by AgentLink.receive (not decoded as JPEG).
image_fps_176x144: 176×144 JPEG frames (quality 80, a textured synthetic scene of ≈ 2.6 kB, a
    little larger than the emulator's renders) sent by image transfer over a real pty whose
    writer is paced at 921600 baud, reassembled by the agent. The line, not the code, is the
    limit: ≈ 92 kB/s over ≈ 3 kB of MAVLink per frame.
"""

from __future__ import annotations

import math
import threading
import time
from collections.abc import Callable, Mapping

import numpy as np

import firmware_proto
from agent.types import CameraFrame, HeadState, Observation, OdometrySample
from drivers import mavlink_codec as mc
from drivers.address import open_transport, parse_address
from drivers.clock import MonotonicClock
from drivers.image_transfer import frame_messages
from drivers.link import AGENT_COMPONENT_ID, open_firmware_link, open_link
from drivers.transport import PacedTransport

N_DECODE_MESSAGES = 20_000
N_CAMERA_FRAMES = 300
FRAME_BYTES = 9_000  # the emulator's 640×480 JPEG frames are 8-10 kB
REPEATS = 5
N_FRAMES = 40
BAUD = 921600


class _Replay:
    """A transport that hands out prepared bytes, READ_BYTES at a time."""

    description = "bench replay"
    READ_BYTES = 4096

    def __init__(self, data: bytes):
        self.data, self.offset = data, 0

    def read(self, timeout_s: float) -> bytes:
        chunk = self.data[self.offset:self.offset + self.READ_BYTES]
        self.offset += len(chunk)
        return chunk

    def write(self, data: bytes) -> None:
        pass

    def close(self) -> None:
        pass


def robot_stream(n_messages: int = N_DECODE_MESSAGES) -> bytes:
    """n_messages frames of the robot's mix: odometry, head, observation, heartbeat in turn."""
    tx = mc.MavlinkCodec(1, 1)
    cov = np.diag([0.01, 0.002])
    msgs = []
    for i in range(n_messages):
        kind = i % 4
        if kind == 0:
            msgs.append(mc.encode_odometry(tx.mav, OdometrySample(i, 0.01 * i, 0.0, 0.001 * i)))
        elif kind == 1:
            msgs.append(mc.encode_head(tx.mav, HeadState(i * 1000, 0.3, 0.1)))
        elif kind == 2:
            msgs.append(mc.encode_observation(tx.mav, Observation("RGB", 1.5, 0.2, cov, i)))
        else:
            msgs.append(tx.mav.heartbeat_encode(10, 0, 0, 0, 4))
    return b"".join(tx.encode(m) for m in msgs)


def camera_stream(n_frames: int = N_CAMERA_FRAMES) -> tuple[bytes, int]:
    """(bytes, messages) of n_frames frames by image transfer, each FRAME_BYTES of seeded noise."""
    tx = mc.MavlinkCodec(1, 1)
    rng = np.random.default_rng(0)
    msgs = []
    for i in range(n_frames):
        msgs += frame_messages(tx.mav, rng.bytes(FRAME_BYTES), i * 33_333, i, 640, 480, 80)
    return b"".join(tx.encode(m) for m in msgs), len(msgs)


def receive_all(stream: bytes) -> int:
    """Typed records and frames AgentLink.receive gives for the stream (heartbeats give none)."""
    replay = _Replay(stream)
    link = open_link(lambda: replay)
    n = 0
    while replay.offset < len(replay.data):
        n += len(link.receive(0.0))
    return n


def parse_buffer_all(stream: bytes) -> int:
    """Messages pymavlink's parse_buffer gives for the stream, fed in the same reads."""
    mav = firmware_proto.dialect().MAVLink(None, 1, AGENT_COMPONENT_ID)
    n = 0
    for at in range(0, len(stream), _Replay.READ_BYTES):
        n += len(mav.parse_buffer(stream[at:at + _Replay.READ_BYTES]) or ())
    return n


def best_seconds(runs: Mapping[str, tuple[Callable[[], int], int]], repeats: int = REPEATS
                 ) -> dict[str, tuple[float, float]]:
    """Per named (run, messages expected): its shortest wall and CPU seconds over `repeats` rounds
    that call every run once, in turn; each call must give the messages expected."""
    best = {name: (math.inf, math.inf) for name in runs}
    for _ in range(repeats):
        for name, (run, expected) in runs.items():
            wall, cpu = time.perf_counter(), time.process_time()
            n = run()
            wall, cpu = time.perf_counter() - wall, time.process_time() - cpu
            if n != expected:
                raise RuntimeError(f"the bench stream decoded {n} of {expected} messages")
            best[name] = (min(best[name][0], wall), min(best[name][1], cpu))
    return best


def decode_rates(n_messages: int = N_DECODE_MESSAGES, n_frames: int = N_CAMERA_FRAMES) -> dict[str, float]:
    """The decode keys of this group (module docstring) for a stream of n_messages robot messages
    and one of n_frames camera frames."""
    stream = robot_stream(n_messages)
    typed = n_messages - n_messages // 4  # all but the heartbeats
    frames, n_frame_messages = camera_stream(n_frames)
    best = best_seconds({"receive": (lambda: receive_all(stream), typed),
                         "parse_buffer": (lambda: parse_buffer_all(stream), n_messages),
                         "camera_receive": (lambda: receive_all(frames), n_frames),
                         "camera_parse_buffer": (lambda: parse_buffer_all(frames), n_frame_messages)})
    (wall_s, cpu_s), (_, parse_cpu_s) = best["receive"], best["parse_buffer"]
    camera_cpu_s, camera_parse_cpu_s = best["camera_receive"][1], best["camera_parse_buffer"][1]
    return {"decode_msgs_per_s": round(n_messages / wall_s, 1), "decode_cpu_msgs_per_s": round(n_messages / cpu_s, 1),
            "parse_buffer_cpu_msgs_per_s": round(n_messages / parse_cpu_s, 1),
            "decode_vs_parse_buffer": round(parse_cpu_s / cpu_s, 3),
            "camera_decode_cpu_msgs_per_s": round(n_frame_messages / camera_cpu_s, 1),
            "camera_parse_buffer_cpu_msgs_per_s": round(n_frame_messages / camera_parse_cpu_s, 1),
            "camera_decode_vs_parse_buffer": round(camera_parse_cpu_s / camera_cpu_s, 3)}


def scene_176x144(seed: int = 0) -> np.ndarray:
    """A camera-like test image: lit floor gradient, coloured landmarks, sensor noise."""
    rng = np.random.default_rng(seed)
    yy, xx = np.mgrid[0:144, 0:176].astype(np.float32)
    img = np.dstack([90 + 0.3 * yy, 100 + 0.2 * xx, 110 + 0.25 * yy]).astype(np.float32)
    for colour, (x, y) in zip([(0, 0, 255), (0, 255, 0), (255, 0, 0)], [(30, 40), (90, 60), (140, 30)],
                              strict=True):
        img[y:y + 24, x:x + 16] = colour
    img += rng.normal(0, 3, img.shape)
    return np.clip(img, 0, 255).astype(np.uint8)


def image_fps() -> float:
    clock = MonotonicClock()
    agent = open_link("pty", clock)
    slave = parse_address(f"{agent.peer_path}:{BAUD}")
    robot = open_firmware_link(lambda: PacedTransport(open_transport(slave), BAUD, clock), clock)
    image = scene_176x144()

    def send_frames() -> None:
        for i in range(N_FRAMES):
            robot.send_frame(CameraFrame(clock.now_us(), image=image), frame_index=i, jpeg_quality=80)

    sender = threading.Thread(target=send_frames, daemon=True)
    arrivals: list[float] = []
    sender.start()
    deadline = time.monotonic() + 60.0
    while len(arrivals) < N_FRAMES and time.monotonic() < deadline:
        for m in agent.receive(0.05):
            if isinstance(m, CameraFrame):
                arrivals.append(time.perf_counter())
    sender.join(timeout=5.0)
    robot.close()
    agent.close()
    if len(arrivals) < 2:
        return 0.0
    return (len(arrivals) - 1) / (arrivals[-1] - arrivals[0])


def run() -> dict[str, float]:
    return {**decode_rates(), "image_fps_176x144": round(image_fps(), 2)}
