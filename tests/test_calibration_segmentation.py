"""Sphere segmentation and the stereo sphere-centre geometry on synthetic images: centroids,
shape gates, hole filling, the silhouette ellipse and blob matching."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from agrt.errors import PerceptionError
from agrt.geometry import make_T
from agrt.perception.calibration import (
    CalibrationError, detect_sphere_centres, silhouette_ellipse, sphere_centre, triangulate)
from agrt.perception.segmentation import Blob, BlobLimits, ColourSegmenter, SphereSegmenter, blobs_from_mask
from agrt.perception.stereo import StereoFrame
from drivers.sim_scene import Box, SimScene, Sphere

ORANGE = (1.0, 0.45, 0.0)
TABLE_RGB = (0.55, 0.45, 0.35)  # nearly the same hue as the spheres, low saturation
K = np.array([[360.0, 0, 336.0], [0, 360.0, 188.0], [0, 0, 1.0]])
W, H, B = 672, 376, 0.063


def _image(bg=TABLE_RGB) -> np.ndarray:
    return np.tile((np.array(bg) * 255).astype(np.uint8), (H, W, 1))


def _disc(img, u, v, r, rgb=ORANGE) -> None:
    uu, vv = np.meshgrid(np.arange(W), np.arange(H))
    img[(uu - u) ** 2 + (vv - v) ** 2 <= r * r] = (np.array(rgb) * 255).astype(np.uint8)


def test_disc_centroid_is_sub_pixel_and_shaded_background_ignored():
    img = _image()
    img[:, : W // 2] //= 3  # dark half of the table: same hue, never sphere-saturated
    _disc(img, 200.3, 150.6, 14.0)
    img_dim = (img * 0.4).astype(np.uint8)
    for im in (img, img_dim):
        (b,) = ColourSegmenter(ORANGE).segment(im)
        assert abs(b.u_px - 200.3) < 0.1 and abs(b.v_px - 150.6) < 0.1  # digitisation: ~0.04 px rms
        assert abs(b.radius_px - 14.0) < 0.2 and b.axis_ratio > 0.97 and 0.95 < b.fill_ratio < 1.05


def test_shape_and_size_gates_reject_with_a_reason():
    img = _image()
    _disc(img, 100, 100, 2.0)  # too small
    cv2.rectangle(img, (300, 100), (380, 110), (255, 115, 0), -1)  # elongated
    _disc(img, 0, 200, 15.0)  # cut by the border
    _disc(img, 500, 250, 15.0)  # the only sphere
    seg = ColourSegmenter(ORANGE)
    blobs = seg.segment_all(img)
    reasons = sorted(b.reject_reason.split(" ")[0] for b in blobs)
    assert reasons == ["", "area", "elongated", "touches"]
    assert [(round(b.u_px), round(b.v_px)) for b in seg.segment(img)] == [(500, 250)]


def test_specular_hole_is_filled():
    img = _image()
    _disc(img, 300, 200, 15.0)
    _disc(img, 296, 196, 4.0, (1.0, 1.0, 1.0))  # white highlight: not orange
    (b,) = ColourSegmenter(ORANGE).segment(img)
    assert abs(b.u_px - 300) < 0.1 and abs(b.v_px - 200) < 0.1


def test_bad_segmenter_arguments_are_errors():
    with pytest.raises(PerceptionError, match="saturation"):
        ColourSegmenter((0.5, 0.5, 0.5))
    with pytest.raises(PerceptionError, match="uint8"):
        ColourSegmenter(ORANGE).segment(np.zeros((10, 10, 3), np.float32))


def test_mask_segmenters_plug_in():
    class MaskSegmenter(SphereSegmenter):  # e.g. a learned model producing a mask
        def segment(self, rgb):
            return [b for b in blobs_from_mask(rgb[..., 0] > 200, rgb, BlobLimits()) if b.ok]

    img = _image((0, 0, 0))
    _disc(img, 300, 200, 10.0)
    (b,) = MaskSegmenter().segment(img)
    assert isinstance(b, Blob) and abs(b.u_px - 300) < 0.05


def test_silhouette_ellipse_matches_the_rendered_sphere():
    """The centroid of a rendered off-axis sphere is the predicted ellipse centre, which lies
    outward of the projected centre by ~0.4 px; the corrected triangulation is exact."""
    c = np.array([-0.15, 0.09, 0.42])
    table = Box("t", make_T(p=[0, 0, 2.0]), np.array([5.0, 5.0, 0.01]), np.array(TABLE_RGB), "plain")
    scene = SimScene([table], [Sphere("s", c, 0.02, np.array(ORANGE))], Box("o", make_T(p=[0, 0, -5]),
                     np.ones(3) * 0.01, np.zeros(3)))
    T_cam = make_T()  # world = left camera
    imgs = [scene.render(T, K, W, H)[0] for T in (T_cam, make_T(p=[B, 0, 0]))]
    (bl,), (br,) = (ColourSegmenter(ORANGE).segment(im) for im in imgs)
    centre_px, r_px = silhouette_ellipse(c, 0.02, K)
    proj = K[:2, :2] @ (c[:2] / c[2]) + K[:2, 2]
    assert np.hypot(*(centre_px - proj)) > 0.3  # the bias exists
    assert np.hypot(bl.u_px - centre_px[0], bl.v_px - centre_px[1]) < 0.1
    assert abs(bl.radius_px - r_px) < 0.15
    raw = triangulate(np.array([bl.u_px, bl.v_px]), np.array([br.u_px, br.v_px]), K, B)
    fixed = sphere_centre(bl, br, K, B, 0.02, iters=2)
    assert np.linalg.norm(fixed - c) < 0.5 * np.linalg.norm(raw - c) and np.linalg.norm(fixed - c) < 1e-3


def test_wrong_disparity_for_the_blob_size_is_not_matched():
    """Blobs on the same rows but with a disparity that contradicts their size (a sphere of
    the configured radius would look much bigger or smaller) are not matched."""
    left, right = _image(), _image()
    for u in (200, 330, 460):
        _disc(left, u, 188, 12.0)
        _disc(right, u - 90, 188, 12.0)  # 90 px disparity = 0.25 m: a 20 mm sphere would be r ~ 29 px
    fr = StereoFrame("head", 0, 0, left, right, K, B)
    with pytest.raises(CalibrationError, match=r"unmatched sphere blobs \(3 blob\(s\) left, 3 right, 0 matched\)"):
        detect_sphere_centres(fr, ColourSegmenter(ORANGE), 0.02)
    right = _image()
    for u in (200, 330, 460):
        _disc(right, u - 37.8, 188, 12.0)  # 37.8 px = 0.6 m: r = 12 px fits
    got = detect_sphere_centres(StereoFrame("head", 0, 0, left, right, K, B), ColourSegmenter(ORANGE), 0.02)
    assert np.allclose(got[:, 2], 0.6, atol=0.01)
