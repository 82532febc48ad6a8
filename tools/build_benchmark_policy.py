#!/usr/bin/env python
"""Build a RISE-like benchmark policy of realistic size with random (seeded) weights.

Architecture: per-point MLP (6 -> 64 -> 128 -> d) -> scatter-max of point features into a
``grid^3`` voxel grid over the crop box (tokens, empty cells are zero) + learned positional
embeddings -> transformer encoder (4 layers, d 256, 8 heads, ff 2048, pre-norm) -> learned
readout queries (2T + 1) cross-attending to the tokens -> obj head, head head (T x 9 each) and
a termination head (sigmoid). ~5.7 M parameters at the defaults.

Outputs are squashed into a plausible range so the chunk passes the runtime's checks and the
whole pipeline can be benchmarked: object positions within 5 cm of the crop-box centre, head
translations within 2 cm, rotations near identity. The numbers mean nothing; only the cost does.

Usage: ``python tools/build_benchmark_policy.py --out bench.pt [--format pt|pt2] [--points 8192]
[--fixed] [--threads 2]``; after saving it loads the file and prints load and inference times
at ``--points`` points (``--fixed`` exports for exactly that many points).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np
import torch
from torch import nn

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from agrt import timing  # noqa: E402
from agrt.policy.loader import load_policy, save_policy, synthetic_cloud  # noqa: E402
from agrt.policy.metadata import ObservationSpec, PolicyMetadata  # noqa: E402

CROP_MIN_M, CROP_MAX_M = (-0.2, -0.4, -0.03), (0.7, 0.5, 0.6)


class BenchmarkPolicy(nn.Module):
    """forward(points (1, N, 6)) -> obj (1, T, 9), head (1, T, 9), terminate (1,)."""

    def __init__(
        self,
        horizon: int = 20,
        grid: int = 8,
        d_model: int = 256,
        nhead: int = 8,
        layers: int = 4,
        ff: int = 2048,
        crop_min_m=CROP_MIN_M,
        crop_max_m=CROP_MAX_M,
    ):
        super().__init__()
        lo, hi = torch.tensor(crop_min_m), torch.tensor(crop_max_m)
        self.register_buffer("crop_min_m", lo)  # (3,)
        self.register_buffer("cell_m", (hi - lo) / grid)  # (3,)
        self.register_buffer("centre_m", (lo + hi) / 2)  # (3,)
        self.register_buffer("rot6d_identity", torch.tensor([1.0, 0.0, 0.0, 0.0, 1.0, 0.0]))
        self.horizon, self.grid, self.d_model = horizon, grid, d_model
        self.n_cells = grid * grid * grid  # G tokens
        self.point_mlp = nn.Sequential(
            nn.Linear(6, 64), nn.ReLU(), nn.Linear(64, 128), nn.ReLU(), nn.Linear(128, d_model)
        )
        self.pos_emb = nn.Parameter(torch.randn(grid**3, d_model) * 0.02)  # (G, d)
        layer = nn.TransformerEncoderLayer(
            d_model, nhead, ff, dropout=0.0, batch_first=True, norm_first=True
        )
        self.encoder = nn.TransformerEncoder(layer, layers, enable_nested_tensor=False)
        self.queries = nn.Parameter(torch.randn(2 * horizon + 1, d_model) * 0.02)  # (2T+1, d)
        self.readout = nn.MultiheadAttention(d_model, nhead, batch_first=True)
        self.obj_out = nn.Linear(d_model, 9)
        self.head_out = nn.Linear(d_model, 9)
        self.term_out = nn.Linear(d_model, 1)

    def tokens(self, points: torch.Tensor) -> torch.Tensor:
        """Voxel tokens (1, G, d): scatter-max of per-point features by grid cell."""
        feats = self.point_mlp(points)  # (1, N, d)
        cell = torch.floor((points[:, :, :3] - self.crop_min_m) / self.cell_m)
        cell = cell.clamp(0, self.grid - 1).long()  # (1, N, 3)
        idx = (cell[:, :, 0] * self.grid + cell[:, :, 1]) * self.grid + cell[:, :, 2]  # (1, N)
        idx = idx.unsqueeze(2).expand(-1, -1, self.d_model)  # (1, N, d)
        empty = torch.zeros(
            points.shape[0], self.n_cells, self.d_model, dtype=feats.dtype, device=feats.device
        )
        return empty.scatter_reduce(1, idx, feats, reduce="amax", include_self=False) + self.pos_emb

    def forward(self, points: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        enc = self.encoder(self.tokens(points))  # (1, G, d)
        q = self.queries.unsqueeze(0).expand(points.shape[0], -1, -1)  # (1, 2T+1, d)
        r, _ = self.readout(q, enc, enc, need_weights=False)  # (1, 2T+1, d)
        T = self.horizon
        obj, head = self.obj_out(r[:, :T]), self.head_out(r[:, T : 2 * T])  # (1, T, 9)
        obj = torch.cat(
            [
                self.centre_m + 0.05 * torch.tanh(obj[..., :3]),
                self.rot6d_identity + 0.1 * torch.tanh(obj[..., 3:]),
            ],
            dim=-1,
        )
        head = torch.cat(
            [
                0.02 * torch.tanh(head[..., :3]),
                self.rot6d_identity + 0.1 * torch.tanh(head[..., 3:]),
            ],
            dim=-1,
        )
        terminate = torch.sigmoid(self.term_out(r[:, 2 * T])).reshape(-1)  # (1,)
        return obj, head, terminate


def benchmark_metadata(horizon: int = 20, fixed_num_points: int | None = None) -> PolicyMetadata:
    return PolicyMetadata(
        name="benchmark-rise-like",
        horizon=horizon,
        dt_s=0.1,
        observation=ObservationSpec(
            crop_min_m=CROP_MIN_M,
            crop_max_m=CROP_MAX_M,
            voxel_size_m=0.005,
            max_points=8192,
            min_points=200,
        ),
        termination_threshold=0.5,
        fixed_num_points=fixed_num_points,
        producer="tools/build_benchmark_policy.py (random weights, seed 0)",
    )


def build_benchmark_policy(
    out: str | Path, fixed_num_points: int | None = None, seed: int = 0, **arch
) -> PolicyMetadata:
    """Build with seeded random weights and save (format from the suffix); ``arch``: widths."""
    torch.manual_seed(seed)
    module = BenchmarkPolicy(**arch).eval()
    meta = benchmark_metadata(module.horizon, fixed_num_points)
    return save_policy(module, out, meta)


def time_policy(path: Path, n_points: int, threads: int, runs: int = 30) -> None:
    torch.set_num_threads(threads)
    policy = load_policy(path, device="cpu")
    cloud = synthetic_cloud(policy.metadata, n_points, seed=1)
    ms = []
    for _ in range(runs):
        policy.predict(cloud)
        ms.append(policy.last_inference_ms)
    print(
        f"load {policy.load_ms:.0f} ms (incl. warm-up); inference at {n_points} points, "
        f"{threads} thread(s), n={runs}: median {np.median(ms):.1f} ms, "
        f"p90 {np.percentile(ms, 90):.1f} ms"
    )


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--out", required=True, type=Path, help="output file (.pt or .pt2)")
    ap.add_argument("--format", choices=("pt", "pt2"), help="default: from the --out suffix")
    ap.add_argument(
        "--points", type=int, default=8192, help="cloud size for the timing (and --fixed)"
    )
    ap.add_argument("--fixed", action="store_true", help="export for exactly --points points")
    ap.add_argument("--threads", type=int, default=2, help="torch CPU threads for the timing")
    args = ap.parse_args(argv)
    out = args.out.with_suffix("." + args.format) if args.format else args.out
    t0 = timing.perf_s()
    meta = build_benchmark_policy(out, fixed_num_points=args.points if args.fixed else None)
    n_params = sum(p.numel() for p in BenchmarkPolicy().parameters())
    print(
        f"wrote {out} ({meta.name}, {n_params / 1e6:.2f} M parameters) "
        f"in {timing.perf_s() - t0:.1f} s"
    )
    time_policy(out, args.points, args.threads)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
