"""Recorded and bus stereo sources: the on-disk episode format (round trip, replay timing,
errors naming the file), RecordingTee, and BusStereoSource over a real zenoh loopback."""

from __future__ import annotations

import json
import time

import numpy as np
import pytest

from agrt.bus.codec import pack
from agrt.bus.session import Bus
from agrt.timing import now_ns
from agrt.errors import PerceptionError
from agrt.perception.bus_source import BusStereoSource, publish_stereo
from agrt.perception.recording import RecordingEnded, RecordingSource, RecordingTee, RecordingWriter
from agrt.perception.stereo import StereoFrame

K = np.array([[50.0, 0, 32.0], [0, 50.0, 24.0], [0, 0, 1.0]])


def frames(n: int, dt_ms: float = 40.0, t0_ns: int = 1_700_000_000_000_000_000, camera="head"):
    rng = np.random.default_rng(7)
    return [StereoFrame(camera, 10 + i, t0_ns + int(i * dt_ms * 1e6),
                        rng.integers(0, 256, (48, 64, 3), dtype=np.uint8),
                        rng.integers(0, 256, (48, 64, 3), dtype=np.uint8), K.copy(), 0.063)
            for i in range(n)]


def record(path, fs) -> None:
    with RecordingWriter(path) as w:
        for f in fs:
            w.write(f)


def assert_same(a: StereoFrame, b: StereoFrame, t_offset_ns: int = 0) -> None:
    assert (a.camera, a.seq, a.t_exposure_ns + t_offset_ns) == (b.camera, b.seq, b.t_exposure_ns)
    np.testing.assert_array_equal(a.left, b.left)
    np.testing.assert_array_equal(a.right, b.right)
    np.testing.assert_array_equal(a.K, b.K)
    assert a.baseline_m == b.baseline_m


def test_recording_round_trip_is_exact(tmp_path):
    fs = frames(5)
    record(tmp_path / "ep", fs)
    meta = json.loads((tmp_path / "ep" / "meta.json").read_text())
    assert meta["version"] == 1 and meta["width_px"] == 64 and meta["camera"] == "head"
    lines = (tmp_path / "ep" / "frames.jsonl").read_text().splitlines()
    assert json.loads(lines[0]) == {"seq": 10, "t_exposure_ns": fs[0].t_exposure_ns,
                                    "left": "left/00000010.png", "right": "right/00000010.png"}
    src = RecordingSource(tmp_path / "ep", speed=None, rebase_timestamps=False)
    assert len(src) == 5
    for f in fs:
        assert_same(f, src.read(1.0))
    with pytest.raises(RecordingEnded, match="ended after 5 frames"):
        src.read(1.0)


def test_replay_keeps_recorded_timing_or_runs_at_maximum_speed(tmp_path):
    record(tmp_path / "ep", frames(5, dt_ms=60.0))
    src = RecordingSource(tmp_path / "ep")  # recorded speed, rebased stamps
    t_start, t0_ns = time.monotonic(), now_ns()
    got = [src.read(1.0) for _ in range(5)]
    elapsed = time.monotonic() - t_start
    assert 0.22 < elapsed < 0.6  # 4 intervals of 60 ms
    assert abs(got[0].t_exposure_ns - t0_ns) < 50_000_000
    assert np.allclose(np.diff([f.t_exposure_ns for f in got]), 60e6)
    record(tmp_path / "slow", frames(5, dt_ms=1000.0))
    fast = RecordingSource(tmp_path / "slow", speed=None)
    t_start = time.monotonic()
    assert [fast.read(1.0).seq for _ in range(5)] == [10, 11, 12, 13, 14]
    assert time.monotonic() - t_start < 2.0  # 4 s recorded


def test_replay_at_recorded_speed_skips_late_frames_and_times_out(tmp_path):
    record(tmp_path / "ep", frames(6, dt_ms=50.0))
    src = RecordingSource(tmp_path / "ep", rebase_timestamps=False)
    assert src.read(1.0).seq == 10
    time.sleep(0.17)  # frames 11..13 are due; a live camera hands out the newest
    assert src.read(1.0).seq == 13 and src.skipped == 2
    record(tmp_path / "sparse", frames(2, dt_ms=2000.0))
    sparse = RecordingSource(tmp_path / "sparse")
    sparse.read(1.0)
    with pytest.raises(PerceptionError, match="for 0.05 s: the next one is due in"):
        sparse.read(0.05)


def test_recording_errors_name_the_file(tmp_path):
    ep = tmp_path / "ep"
    record(ep, frames(3))
    with pytest.raises(PerceptionError, match="already holds meta.json"):
        RecordingWriter(ep)
    with pytest.raises(PerceptionError, match=str(tmp_path / "none" / "meta.json")):
        RecordingSource(tmp_path / "none")
    (ep / "right" / "00000011.png").write_bytes(b"not a png")
    src = RecordingSource(ep, speed=None)
    src.read(1.0)
    with pytest.raises(PerceptionError, match="00000011.png is missing or not a readable PNG"):
        src.read(1.0)
    index = ep / "frames.jsonl"
    good = index.read_text()
    index.write_text(good + '{"seq": 13, "t_exp')  # torn last line: ignored
    assert len(RecordingSource(ep)) == 3
    index.write_text(good.replace('"seq": 11', '"seq": "x"'))
    with pytest.raises(PerceptionError, match="frames.jsonl line 2: needs int seq"):
        RecordingSource(ep)
    (ep / "meta.json").write_text("{")
    with pytest.raises(PerceptionError, match="meta.json: not valid JSON"):
        RecordingSource(ep)


def test_writer_refuses_a_frame_from_another_camera_setup(tmp_path):
    a, b = frames(2)
    with RecordingWriter(tmp_path / "ep") as w:
        w.write(a)
        b.K = b.K * 1.01
        with pytest.raises(PerceptionError, match="differs from the recording's meta.json"):
            w.write(b)


def test_tee_records_what_it_reads(tmp_path):
    fs = frames(4)
    record(tmp_path / "src", fs)
    tee = RecordingTee(RecordingSource(tmp_path / "src", speed=None, rebase_timestamps=False), tmp_path / "copy")
    with tee:
        read = [tee.read(1.0) for _ in range(4)]
    assert tee.dropped == 0 and tee.error is None
    back = RecordingSource(tmp_path / "copy", speed=None, rebase_timestamps=False)
    for f, r in zip(fs, read):
        assert_same(f, r)
        assert_same(f, back.read(1.0))


# ---------------------------------------------------------------- bus
def wait_until(cond, timeout_s=5.0) -> bool:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if cond():
            return True
        time.sleep(0.01)
    return False


def test_bus_source_newest_frame_malformed_payloads_and_timeout(bus_cfg):
    cam, rx = Bus(bus_cfg, "camera"), Bus(bus_cfg, "runtime")
    try:
        src = BusStereoSource(rx, "head", queue_size=2)
        probe = frames(1, t0_ns=1)[0]

        def connected() -> bool:
            publish_stereo(cam, probe)  # the sessions need a moment to find each other
            return src.received > 0

        assert wait_until(connected)
        src.read(1.0)
        fs = frames(3)
        for f in fs:
            publish_stereo(cam, f)
        assert wait_until(lambda: src.received >= 4)
        assert_same(fs[-1], src.read(1.0))  # the newest; older ones dropped
        assert src.dropped >= 2
        raw = cam.publisher(cam.keys.camera_stereo("head"))
        raw.put(b"\x00garbage")
        raw.put(pack("stereo_frame", {"camera": "head", "seq": 1}))  # fields missing
        assert wait_until(lambda: src.decode_errors >= 2)
        publish_stereo(cam, fs[0])  # older than the last returned frame: never handed out
        with pytest.raises(PerceptionError, match="no frame from camera 'head' for 0.2 s") as e:
            src.read(0.2)
        assert "2 malformed" in str(e.value) and src.stale == 1
        src.close()
    finally:
        cam.close()
        rx.close()
