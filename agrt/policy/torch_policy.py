"""The loaded policy: a policy program running in this process (DESIGN §3).

:class:`TorchPolicy` wraps a TorchScript module or an exported program's module (made by
:func:`agrt.policy.loader.load_policy`) and checks its input cloud and its output shapes;
:func:`synthetic_cloud` is the seeded warm-up and export example input.
"""

from __future__ import annotations


import numpy as np
import torch

from agrt import timing
from agrt.errors import PolicyError
from agrt.policy.interface import Policy, PolicyOutput
from agrt.policy.metadata import PolicyMetadata

WARMUP_MAX_POINTS = 2048
WARMUP_RUNS = 2


def synthetic_cloud(meta: PolicyMetadata, n: int | None = None, seed: int = 0) -> np.ndarray:
    """A seeded cloud (n, 6) float32 inside the crop box, grey rgb (no task object colour).

    ``n`` defaults to ``fixed_num_points`` or ``min(max_points, 2048)``.
    """
    obs = meta.observation
    if n is None:
        n = meta.fixed_num_points or min(obs.max_points, WARMUP_MAX_POINTS)
    rng = np.random.default_rng(seed)
    xyz_m = rng.uniform(obs.crop_min_m, obs.crop_max_m, size=(n, 3))  # (n, 3) world
    rgb = 0.5 + rng.uniform(-0.1, 0.1, size=(n, 1)) + rng.uniform(-0.02, 0.02, size=(n, 3))
    return np.concatenate([xyz_m, rgb], axis=1).astype(np.float32)


class TorchPolicy(Policy):
    """A policy program running in this process on ``device``."""

    def __init__(
        self,
        program,
        meta: PolicyMetadata,
        device: torch.device,
        source: str,
        kind: str,
        resample_to_fixed: bool = False,
    ):
        self._program = program
        self._meta = meta
        self.device = device
        self.source = source
        self.kind = kind  # "torchscript" | "export"
        self.resample_to_fixed = resample_to_fixed
        self.load_ms = float("nan")
        self._last_inference_ms = float("nan")

    @property
    def metadata(self) -> PolicyMetadata:
        return self._meta

    @property
    def last_inference_ms(self) -> float:
        return self._last_inference_ms

    def warm_up(self, runs: int = WARMUP_RUNS) -> None:
        """Run the synthetic cloud ``runs`` times; outputs must have the metadata's shapes and be
        finite. TorchScript's profiling executor optimizes on the 2nd call (~200 ms for the
        benchmark network), so one run would leave that cost to the first real inference.

        A program may keep episode state in buffers (the task reference policies remember the
        target's last clear view): every buffer is restored afterwards, so the synthetic cloud
        leaves no trace in what the first real observation sees."""
        cloud = synthetic_cloud(self._meta)
        saved = self._buffers_snapshot()
        try:
            self._warm_up_runs(cloud, runs)
        finally:
            self._restore_buffers(saved)

    def _buffers_snapshot(self) -> dict[str, torch.Tensor]:
        named = getattr(self._program, "named_buffers", None)
        return {} if named is None else {k: b.detach().clone() for k, b in named()}

    def _restore_buffers(self, saved: dict[str, torch.Tensor]) -> None:
        if not saved:
            return
        live = dict(self._program.named_buffers())
        with torch.no_grad():
            for k, v in saved.items():
                live[k].copy_(v)

    def _warm_up_runs(self, cloud: np.ndarray, runs: int) -> None:
        for _ in range(runs):
            out = self._infer(cloud, stage="warm-up")
            parts = {"obj": out.obj_pose9, "head": out.head_pose9, "terminate": out.terminate}
            for name, a in parts.items():
                if not np.all(np.isfinite(a)):
                    raise PolicyError(
                        f"{self.source}: warm-up output '{name}' is not finite: "
                        f"{np.ravel(a)[:9].tolist()}"
                    )

    def predict(self, points_xyzrgb: np.ndarray) -> PolicyOutput:
        """Infer one chunk from a cloud (N, 6) float32 in world. Values are not validated here:
        run :func:`agrt.policy.interface.validate_output` before any motion.

        A fixed-shape program (``fixed_num_points`` K) accepts exactly K points; with
        ``resample_to_fixed`` a cloud of N != K points is deterministically subsampled
        (evenly spaced indices) or padded (the cloud repeated in order) to K points.
        """
        pts = self._check_input(points_xyzrgb)
        return self._infer(self._fit_point_count(pts), stage="inference")

    def _check_input(self, pts) -> np.ndarray:
        if not isinstance(pts, np.ndarray) or pts.ndim != 2 or pts.shape[1] != 6:
            shape = getattr(pts, "shape", type(pts).__name__)
            raise PolicyError(
                f"{self.source}: points must be an (N, 6) array [x y z r g b], got {shape}"
            )
        if pts.dtype != np.float32:
            raise PolicyError(f"{self.source}: points must be float32, got {pts.dtype}")
        obs, n = self._meta.observation, pts.shape[0]
        if not obs.min_points <= n <= obs.max_points:
            raise PolicyError(
                f"{self.source}: cloud has {n} points; this policy takes "
                f"[{obs.min_points}, {obs.max_points}] (min_points, max_points)"
            )
        if not np.all(np.isfinite(pts)):
            raise PolicyError(f"{self.source}: points contain non-finite values")
        return pts

    def _fit_point_count(self, pts: np.ndarray) -> np.ndarray:
        k, n = self._meta.fixed_num_points, pts.shape[0]
        if k is None or n == k:
            return pts
        if not self.resample_to_fixed:
            raise PolicyError(
                f"{self.source}: policy was exported for exactly {k} points, got {n}; "
                "resample the cloud or load with resample_to_fixed=True"
            )
        idx = np.linspace(0, n - 1, k).round().astype(np.int64) if n > k else np.arange(k) % n
        return pts[idx]

    def _infer(self, pts: np.ndarray, stage: str) -> PolicyOutput:
        t0 = timing.perf_s()
        try:
            with torch.inference_mode():
                x = torch.from_numpy(np.array(pts, dtype=np.float32, copy=True)).to(self.device)
                raw = self._program(x.unsqueeze(0))  # (1, N, 6)
                obj, head, term = self._unpack(raw, stage)
        except PolicyError:
            raise
        except Exception as e:  # a model failing on an input is a policy fault, not a crash
            raise PolicyError(
                f"{self.source}: {stage} failed on a cloud of {pts.shape[0]} points: "
                f"{type(e).__name__}: {e}"
            ) from None
        self._last_inference_ms = (timing.perf_s() - t0) * 1e3
        return PolicyOutput(obj_pose9=obj, head_pose9=head, terminate=float(term))

    def _unpack(self, raw, stage: str) -> tuple[np.ndarray, np.ndarray, float]:
        T = self._meta.horizon
        want = ((1, T, 9), (1, T, 9), (1,))
        got = tuple(
            tuple(t.shape) if isinstance(t, torch.Tensor) else type(t).__name__
            for t in (raw if isinstance(raw, (tuple, list)) else (raw,))
        )
        if got != want:
            raise PolicyError(
                f"{self.source}: {stage} output shapes {got}; expected (obj, head, terminate) "
                f"= {want} for horizon T={T} from the metadata"
            )
        obj, head, term = (t.detach().to("cpu", torch.float64).numpy() for t in raw)
        return obj[0], head[0], float(term[0])
