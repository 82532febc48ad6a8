"""The stereo camera process replays a recording onto the bus, where the runtime's source reads it."""

from __future__ import annotations

import subprocess
import sys

import numpy as np

from agrt.bus.session import Bus
from agrt.config.load import REPO_ROOT
from agrt.perception.bus_source import BusStereoSource
from agrt.perception.recording import RecordingWriter
from agrt.perception.stereo import StereoFrame
from e2e_util import rig_copy

from conftest import free_base_port


def test_recording_is_published_as_stereo_frames(tmp_path):
    rig_path = rig_copy(tmp_path, "ur5", free_base_port(), "stereo_cam")
    rng = np.random.default_rng(0)
    K = np.array([[360.0, 0, 336], [0, 360.0, 188], [0, 0, 1]])
    frames = []
    w = RecordingWriter(tmp_path / "rec")
    try:
        for i in range(5):
            L = rng.integers(0, 255, (376, 672, 3), dtype=np.uint8)
            fr = StereoFrame("head", i + 1, 1_000_000_000 + i * 100_000_000, L, np.roll(L, -8, axis=1), K, 0.063)
            w.write(fr)
            frames.append(fr)
    finally:
        w.close()
    from agrt.config import load_rig

    rig = load_rig(rig_path)
    with Bus(rig.bus, "tool") as bus:
        src = BusStereoSource(bus, "head")
        p = subprocess.Popen([sys.executable, "-m", "drivers.stereo_camera", "--rig", str(rig_path), "recording",
                              str(tmp_path / "rec"), "--speed", "1.0", "--loop"], cwd=REPO_ROOT)
        try:
            got = [src.read(10.0) for _ in range(3)]
        finally:
            p.terminate()
            p.wait(10)
    # Read at any point of the loop: seq keeps increasing across the restart.
    assert [g.seq for g in got] == sorted(g.seq for g in got) and len({g.seq for g in got}) == 3
    g = got[-1]
    ref = next(f for f in frames if f.seq == (g.seq - 1) % len(frames) + 1)
    np.testing.assert_array_equal(g.left, ref.left)
    np.testing.assert_array_equal(g.right, ref.right)
    assert g.baseline_m == 0.063

