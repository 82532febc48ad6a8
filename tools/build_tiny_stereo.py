#!/usr/bin/env python
"""Build a tiny, weight-free stereo network that honours the learned-stereo file contract.

It stands in for FoundationStereo in tests and benchmarks: same inputs (ImageNet-normalised
rgb, ``(1, 3, h, w)`` left and right), same output (left-view disparity in pixels of the
input, ``(1, 1, h, w)``), same file format (agrt.perception.depth.save_stereo_model). It has
no learned weights but produces real disparity on textured pairs:

1. grey features at 1/``scale`` resolution (mean of the normalised channels, average-pooled),
   normalised per pixel by the local mean and standard deviation (``window`` x ``window``);
2. a correlation cost volume over ``max_disparity_px / scale`` integer shifts, box-filtered
   (so each level is a zero-mean normalised cross-correlation of patches);
3. arg-max over the shifts with a parabola fit through its neighbours (sub-pixel), times
   ``scale``, bilinearly upsampled to the input size.

Usage: ``python tools/build_tiny_stereo.py --out tiny.pt [--format pt|pt2] [--max-disp 96]
[--scale 2] [--size 188x336]`` (``--size`` fixes the input size; required for ``pt2``).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import torch
import torch.nn.functional as F
from torch import nn

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from agrt.perception.depth import (  # noqa: E402
    StereoInputSpec,
    StereoModelMetadata,
    StereoOutputSpec,
    save_stereo_model,
)

IMAGENET_MEAN = (0.485, 0.456, 0.406)
IMAGENET_STD = (0.229, 0.224, 0.225)


class TinyStereo(nn.Module):
    """ZNCC cost volume + arg-max with parabola refinement; see the module docstring."""

    def __init__(self, max_disparity_px: int = 96, window: int = 5, scale: int = 2):
        super().__init__()
        self.levels = max(2, max_disparity_px // scale)
        self.window = window
        self.scale = scale

    def _box(self, x: torch.Tensor) -> torch.Tensor:
        return F.avg_pool2d(x, self.window, stride=1, padding=self.window // 2, count_include_pad=False)

    def _features(self, img: torch.Tensor) -> torch.Tensor:
        g = img.mean(1, keepdim=True)  # (1, 1, H, W)
        if self.scale > 1:
            g = F.avg_pool2d(g, self.scale, stride=self.scale, ceil_mode=True)
        m = self._box(g)
        var = self._box(g * g) - m * m
        return (g - m) / torch.sqrt(var.clamp_min(0.0) + 1e-4)  # (1, 1, h, w)

    def forward(self, left: torch.Tensor, right: torch.Tensor) -> torch.Tensor:
        H, W = left.shape[2], left.shape[3]
        fl, fr = self._features(left), self._features(right)
        w = fl.shape[3]
        costs = [fl * fr]
        for d in range(1, min(self.levels, w)):  # right feature shifted right by d: fr[u - d]
            costs.append(fl * F.pad(fr[:, :, :, : w - d], (d, 0)))
        vol = self._box(torch.cat(costs, 1))  # (1, D, h, w) patch correlation per shift
        top = vol.shape[1] - 1
        k = vol.argmax(1, keepdim=True)
        km, kp = (k - 1).clamp(0, top), (k + 1).clamp(0, top)
        c0, cm, cp = vol.gather(1, k), vol.gather(1, km), vol.gather(1, kp)
        den = cm - 2.0 * c0 + cp
        off = torch.where(den < -1e-6, 0.5 * (cm - cp) / den.clamp(max=-1e-6), torch.zeros_like(den))
        disp = (k.to(vol.dtype) + off.clamp(-0.5, 0.5)) * float(self.scale)  # (1, 1, h, w)
        if self.scale > 1:
            disp = F.interpolate(disp, size=(H, W), mode="bilinear", align_corners=False)
        return disp


def tiny_metadata(max_disparity_px: int, size_hw: tuple[int, int] | None, scale: int) -> StereoModelMetadata:
    h, w = size_hw if size_hw is not None else (None, None)
    return StereoModelMetadata(
        name=f"tiny_zncc_d{max_disparity_px}_s{scale}",
        input=StereoInputSpec(height_px=h, width_px=w, multiple_of=scale, fit="resize", scale="unit",
                              mean=IMAGENET_MEAN, std=IMAGENET_STD),
        output=StereoOutputSpec(max_disparity_px=float(max_disparity_px)),
        producer="tools/build_tiny_stereo.py",
    )


def build_tiny_stereo(out: str | Path, max_disparity_px: int = 96, scale: int = 2, window: int = 5,
                      size_hw: tuple[int, int] | None = None) -> StereoModelMetadata:
    """Write the tiny model to ``out`` (``.pt`` TorchScript, ``.pt2`` torch.export at
    ``size_hw``); returns the stored metadata."""
    model = TinyStereo(max_disparity_px, window, scale).eval()
    return save_stereo_model(model, out, tiny_metadata(max_disparity_px, size_hw, scale))


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--out", required=True)
    ap.add_argument("--format", choices=("pt", "pt2"), default=None, help="default: from --out suffix")
    ap.add_argument("--max-disp", type=int, default=96, help="max disparity in input pixels")
    ap.add_argument("--scale", type=int, default=2, help="cost volume at 1/scale resolution")
    ap.add_argument("--window", type=int, default=5)
    ap.add_argument("--size", default=None, help="fixed input size HxW (required for pt2)")
    a = ap.parse_args(argv)
    out = Path(a.out)
    if a.format is not None:
        out = out.with_suffix("." + a.format)
    size = tuple(int(v) for v in a.size.lower().split("x")) if a.size else None
    meta = build_tiny_stereo(out, a.max_disp, a.scale, a.window, size)
    print(f"wrote {out}: {meta.name}, content hash {meta.content_hash[:12]}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
