"""Frame-level faults: effect sizes match the configured rates; corrupt frames keep their header."""

import cv2
import numpy as np
import pytest

from drivers.emulator.frame_faults import FrameFaultInjector, FrameFaults


def jpeg(seed=0) -> bytes:
    rng = np.random.default_rng(seed)
    image = cv2.GaussianBlur(rng.integers(0, 256, (144, 176, 3), dtype=np.uint8), (0, 0), 3)
    ok, buf = cv2.imencode(".jpg", image, [cv2.IMWRITE_JPEG_QUALITY, 85])
    assert ok
    return buf.tobytes()


def test_no_faults_passes_frames_untouched():
    frame = jpeg()
    injector = FrameFaultInjector(FrameFaults(), np.random.default_rng(0))
    assert all(injector.apply(frame) is frame for _ in range(50))
    assert injector.dropped == injector.corrupted == 0


@pytest.mark.parametrize("drop_pct,corrupt_pct", [(20.0, 0.0), (0.0, 30.0), (10.0, 10.0)])
def test_fault_rates(drop_pct, corrupt_pct):
    frame = jpeg()
    injector = FrameFaultInjector(FrameFaults(drop_pct, corrupt_pct), np.random.default_rng(1))
    n = 3000
    out = [injector.apply(frame) for _ in range(n)]
    dropped = sum(o is None for o in out)
    corrupted = sum(o is not None and o != frame for o in out)
    assert dropped == injector.dropped and corrupted == injector.corrupted
    p_drop = drop_pct / 100
    p_corrupt = (1 - p_drop) * corrupt_pct / 100
    # three standard errors of a binomial proportion either side
    for count, p in ((dropped, p_drop), (corrupted, p_corrupt)):
        assert abs(count / n - p) <= 3 * np.sqrt(p * (1 - p) / n) + 1e-12


def test_corrupt_frame_keeps_header_and_length_but_not_the_picture():
    frame = jpeg(3)
    injector = FrameFaultInjector(FrameFaults(corrupt_pct=100.0), np.random.default_rng(2))
    original = cv2.imdecode(np.frombuffer(frame, np.uint8), cv2.IMREAD_COLOR)
    for _ in range(20):
        bad = injector.apply(frame)
        assert len(bad) == len(frame) and bad[:64] == frame[:64] and bad != frame
        decoded = cv2.imdecode(np.frombuffer(bad, np.uint8), cv2.IMREAD_COLOR)
        assert decoded is None or not np.array_equal(decoded, original)


def test_rates_out_of_range_are_rejected():
    with pytest.raises(ValueError, match="drop_pct"):
        FrameFaults(drop_pct=120.0)
    with pytest.raises(ValueError, match="corrupt_span"):
        FrameFaults(corrupt_span=0.0)
