"""A policy wrapper that keeps every observation and chunk (same :class:`Policy` interface):
``<dir>/obs_<k>.npz`` with ``points`` (N, 6) world xyz + rgb01, ``obj_pose9`` (T, 9),
``head_pose9`` (T, 9) and ``terminate``, so an episode can be replayed through a policy offline
and its inputs inspected. Files are written after the inference, outside the timed part."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from agrt.policy.interface import Policy, PolicyOutput
from agrt.policy.metadata import PolicyMetadata


class RecordingPolicy(Policy):
    def __init__(self, inner: Policy, out_dir: Path, max_files: int = 2000):
        self.inner, self.out_dir, self.max_files = inner, Path(out_dir), max_files
        self.out_dir.mkdir(parents=True, exist_ok=True)
        self.count = 0

    @property
    def metadata(self) -> PolicyMetadata:
        return self.inner.metadata

    @property
    def last_inference_ms(self) -> float:
        return self.inner.last_inference_ms

    def predict(self, points_xyzrgb: np.ndarray) -> PolicyOutput:
        out = self.inner.predict(points_xyzrgb)
        if self.count < self.max_files:
            np.savez_compressed(self.out_dir / f"obs_{self.count:04d}.npz", points=points_xyzrgb,
                                obj_pose9=out.obj_pose9, head_pose9=out.head_pose9, terminate=out.terminate)
        self.count += 1
        return out
