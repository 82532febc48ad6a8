"""Tests for agrt/policy/loader.py with the reference and benchmark policies (real torch)."""

from __future__ import annotations

import io
import json
import sys
import zipfile
from pathlib import Path

import numpy as np
import pytest
import torch

from agrt.errors import PolicyError
from agrt.policy.interface import validate_output
from agrt.policy.loader import export_program, load_policy, quiet_jit, save_policy, synthetic_cloud
from agrt.policy.metadata import METADATA_ENTRY, content_hash_of

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tools"))
import build_benchmark_policy as bench  # noqa: E402
import build_reference_policy as ref  # noqa: E402

GOAL = np.array(ref.GOALS_WORLD_M["book"])
STEP_M = ref.SPEED_M_S * ref.DT_S
WS_MIN, WS_MAX = np.array(ref.CROP_MIN_M), np.array(ref.CROP_MAX_M)


def scene_cloud(box_centre_m, seed: int = 0) -> np.ndarray:
    """Book scene (N, 6) float32: textured table, 3 orange spheres, the blue box (top, 2 sides)."""
    rng = np.random.default_rng(seed)
    table = np.c_[rng.uniform([-0.2, -0.4], [0.7, 0.5], (2500, 2)), np.full(2500, -0.02)]
    table_rgb = np.array([0.55, 0.45, 0.35]) + rng.uniform(-0.08, 0.08, (2500, 1))
    parts = [np.c_[table, table_rgb]]
    for c in ((0, 0.18, 0), (0, 0, 0), (0.25, 0, 0)):
        d = rng.normal(size=(150, 3))
        d[:, 2] = np.abs(d[:, 2])
        s = np.asarray(c) + 0.02 * d / np.linalg.norm(d, axis=1, keepdims=True)
        parts.append(np.c_[s, np.tile([1.0, 0.45, 0.0], (150, 1))])
    c, h = np.asarray(box_centre_m, dtype=float), np.array([0.025, 0.025, 0.06])
    u = rng.uniform(-1, 1, (300, 3))
    top = c + h * np.c_[u[:, :2], np.ones(300)]
    side_x = c + h * np.c_[np.ones(300), u[:, 1:]]
    side_y = c + h * np.c_[u[:, 0], -np.ones(300), u[:, 2]]
    for face in (top, side_x, side_y):
        parts.append(np.c_[face, np.array([0.1, 0.3, 0.9]) + rng.uniform(-0.05, 0.05, (300, 3))])
    return np.concatenate(parts).astype(np.float32)


@pytest.fixture(scope="module")
def ref_files(tmp_path_factory):
    d = tmp_path_factory.mktemp("ref")
    ref.build_reference_policy(d / "book.pt")
    ref.build_reference_policy(d / "book.pt2")
    return d


def test_pt_and_pt2_give_the_same_outputs(ref_files):
    pt, pt2 = load_policy(ref_files / "book.pt", "cpu"), load_policy(ref_files / "book.pt2", "cpu")
    assert (pt.kind, pt2.kind) == ("torchscript", "export")
    cloud = scene_cloud((0.05, 0.1, 0.2))
    a, b = pt.predict(cloud), pt2.predict(cloud)
    np.testing.assert_allclose(a.obj_pose9, b.obj_pose9, atol=1e-6)
    np.testing.assert_allclose(a.head_pose9, b.head_pose9, atol=1e-6)
    assert a.terminate == pytest.approx(b.terminate, abs=1e-6)
    assert a.obj_pose9.dtype == np.float64 and np.isfinite(pt.last_inference_ms)


def test_reference_tracks_the_box_and_moves_toward_the_goal(ref_files):
    policy = load_policy(ref_files / "book.pt", "cpu")
    centre = np.array([0.0, 0.10, 0.20])
    out = policy.predict(scene_cloud(centre))
    validate_output(out, policy.metadata, WS_MIN, WS_MAX)
    p = out.obj_pose9[:, :3]  # (T, 3)
    p0 = p[0]  # step 0 (due at t_obs) is the observed object centre
    assert np.linalg.norm(p0 - centre) < 0.005
    steps = np.linalg.norm(np.diff(np.vstack([p0, p]), axis=0), axis=1)
    assert np.all(steps <= STEP_M + 1e-6)
    assert np.all(np.diff(np.linalg.norm(p - GOAL, axis=1)) < 0)
    np.testing.assert_allclose(
        out.head_pose9[:, 0], 0.25 * np.linalg.norm(p - p0, axis=1), atol=1e-5
    )
    np.testing.assert_allclose(
        out.Ts_world_obj()[:, :3, :3], np.broadcast_to(np.eye(3), (20, 3, 3))
    )
    assert out.terminate < policy.metadata.termination_threshold


def test_reference_terminates_at_the_goal(ref_files):
    policy = load_policy(ref_files / "book.pt", "cpu")
    out = policy.predict(scene_cloud(GOAL))
    assert out.terminate > 0.9
    assert np.all(np.linalg.norm(out.obj_pose9[:, :3] - GOAL, axis=1) < 0.005)


class _Boom:
    """Unpickling this would create the marker file."""

    def __init__(self, marker: Path):
        self.marker = marker

    def __reduce__(self):
        return (Path.touch, (self.marker,))


def _not_policies(d: Path) -> dict[str, Path]:
    files = {
        "random": d / "random.pt",
        "empty": d / "empty.pt",
        "zip": d / "text.pt",
        "state_dict": d / "state.pt",
        "pickle": d / "evil.pt",
        "legacy": d / "legacy.pt",
    }
    files["random"].write_bytes(np.random.default_rng(0).bytes(4096))
    files["empty"].write_bytes(b"")
    with zipfile.ZipFile(files["zip"], "w") as zf:
        zf.writestr("notes/readme.txt", "not a model")
    torch.save(torch.nn.Linear(6, 9).state_dict(), files["state_dict"])
    torch.save({"x": _Boom(d / "UNPICKLED")}, files["pickle"])
    torch.save(_Boom(d / "UNPICKLED"), files["legacy"], _use_new_zipfile_serialization=False)
    return files


@pytest.mark.parametrize("which", ["random", "empty", "zip", "state_dict", "pickle", "legacy"])
def test_non_policy_files_are_rejected_without_unpickling(tmp_path, which):
    path = _not_policies(tmp_path)[which]
    with pytest.raises(PolicyError, match=path.name):
        load_policy(path, "cpu")
    assert not (tmp_path / "UNPICKLED").exists()


def test_missing_file_is_named(tmp_path):
    with pytest.raises(PolicyError, match="nope.pt: policy file not found"):
        load_policy(tmp_path / "nope.pt", "cpu")


def test_torchscript_without_metadata_is_rejected(tmp_path):
    with quiet_jit():
        torch.jit.save(torch.jit.script(ref.build_reference_module()), str(tmp_path / "bare.pt"))
    with pytest.raises(PolicyError, match="without agrt metadata"):
        load_policy(tmp_path / "bare.pt", "cpu")


def _save_with_raw_meta(tmp_path: Path, edit) -> Path:
    meta = json.loads(ref.build_reference_policy(tmp_path / "good.pt").to_json())
    edit(meta)
    with quiet_jit():
        torch.jit.save(
            torch.jit.script(ref.build_reference_module()),
            str(tmp_path / "bad.pt"),
            _extra_files={METADATA_ENTRY: json.dumps(meta)},
        )
    return tmp_path / "bad.pt"


@pytest.mark.parametrize(
    ("edit", "key"),
    [
        (lambda m: m.update(format_version=2), "format_version"),
        (lambda m: m.pop("horizon"), "horizon"),
        (lambda m: m.update(colour_space="hsv"), "colour_space"),
        (lambda m: m["observation"].update(voxel_size_m=-1), "observation.voxel_size_m"),
        (lambda m: m["output"]["head"].update(relative=False), "output.head.relative"),
    ],
)
def test_bad_metadata_names_the_key(tmp_path, edit, key):
    path = _save_with_raw_meta(tmp_path, edit)
    with pytest.raises(PolicyError, match=rf"(?s)bad\.pt.*'{key}'") as e:
        load_policy(path, "cpu")
    if key == "format_version":
        assert "[1]" in str(e.value)


def test_content_hash_mismatch_is_rejected(tmp_path):
    meta = ref.build_reference_policy(tmp_path / "good.pt")
    other = ref.build_reference_module("unreachable")  # a different program under the same metadata
    with quiet_jit():
        torch.jit.save(
            torch.jit.script(other),
            str(tmp_path / "swapped.pt"),
            _extra_files={METADATA_ENTRY: meta.to_json()},
        )
    with pytest.raises(PolicyError, match="content_hash.*does not match"):
        load_policy(tmp_path / "swapped.pt", "cpu")


class _WrongShapes(torch.nn.Module):
    def __init__(self, horizon: int, width: int):
        super().__init__()
        self.horizon, self.width = horizon, width

    def forward(self, points: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        x = points.mean(dim=1, keepdim=True)[:, :, :1].expand(1, self.horizon, self.width)
        return x, x, torch.sigmoid(x[:, 0, 0])


@pytest.mark.parametrize(("horizon", "width"), [(20, 7), (10, 9)])
def test_wrong_output_shapes_fail_at_load(tmp_path, horizon, width):
    save_policy(_WrongShapes(horizon, width), tmp_path / "shapes.pt", ref.reference_metadata())
    with pytest.raises(PolicyError, match=r"warm-up output shapes.*horizon T=20"):
        load_policy(tmp_path / "shapes.pt", "cpu")


class _AlwaysNaN(torch.nn.Module):
    def forward(self, points: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        x = torch.full((1, 20, 9), float("nan")) + points[:, :1, :1]
        return x, x, torch.zeros(1)


def test_non_finite_warm_up_output_fails_at_load(tmp_path):
    save_policy(_AlwaysNaN(), tmp_path / "nan.pt", ref.reference_metadata())
    with pytest.raises(PolicyError, match="nan.pt: warm-up output 'obj' is not finite"):
        load_policy(tmp_path / "nan.pt", "cpu")


def test_nan_output_passes_warm_up_but_fails_validation(tmp_path):
    ref.build_reference_policy(tmp_path / "nan.pt", "nan")
    policy = load_policy(tmp_path / "nan.pt", "cpu")  # finite on the empty warm-up scene
    out = policy.predict(scene_cloud((0.0, 0.1, 0.2)))
    with pytest.raises(PolicyError, match=r"obj_pose9\[0, 0\] = nan is not finite"):
        validate_output(out, policy.metadata, WS_MIN, WS_MAX)


def test_fixed_shape_pt2_reports_the_expected_point_count(tmp_path):
    ref.build_reference_policy(tmp_path / "fixed.pt2", fixed_num_points=1024)
    cloud = scene_cloud((0.0, 0.1, 0.2))  # 4350 points
    with pytest.raises(PolicyError, match=f"exactly 1024 points, got {len(cloud)}"):
        load_policy(tmp_path / "fixed.pt2", "cpu").predict(cloud)
    resampling = load_policy(tmp_path / "fixed.pt2", "cpu", resample_to_fixed=True)
    for n in (len(cloud), 700):
        out = resampling.predict(cloud[np.linspace(0, len(cloud) - 1, n).astype(int)])
        assert out.obj_pose9.shape == (20, 9) and np.all(np.isfinite(out.obj_pose9))


def test_static_program_without_fixed_metadata_fails_at_load(tmp_path):
    meta = ref.reference_metadata(fixed_num_points=1024)
    program = export_program(ref.build_reference_module(), meta)  # static N = 1024
    save_policy(program, tmp_path / "static.pt2", ref.reference_metadata())  # metadata says dynamic
    with pytest.raises(PolicyError, match="warm-up failed on a cloud of 2048 points.*1024"):
        load_policy(tmp_path / "static.pt2", "cpu")


@pytest.mark.skipif(torch.cuda.is_available(), reason="needs a machine without CUDA")
def test_cuda_unavailable_is_a_policy_error(ref_files):
    with pytest.raises(PolicyError, match="CUDA is not available"):
        load_policy(ref_files / "book.pt", "cuda")


def test_unknown_device_is_rejected(ref_files):
    with pytest.raises(PolicyError, match="'gpu' is not supported"):
        load_policy(ref_files / "book.pt", "gpu")


@pytest.mark.parametrize(
    ("points", "match"),
    [
        (np.zeros((500, 6)), "float32"),
        (np.zeros((500, 3), np.float32), r"\(N, 6\)"),
        (np.zeros((50, 6), np.float32), r"50 points.*\[200, 8192\]"),
        (np.full((500, 6), np.nan, np.float32), "non-finite"),
    ],
)
def test_bad_input_is_a_policy_error(ref_files, points, match):
    policy = load_policy(ref_files / "book.pt", "cpu")
    with pytest.raises(PolicyError, match=match):
        policy.predict(points)


@pytest.mark.parametrize("suffix", [".pt", ".pt2"])
def test_small_benchmark_network_builds_and_loads(tmp_path, suffix):
    arch = dict(grid=4, d_model=32, nhead=4, layers=1, ff=64)
    bench.build_benchmark_policy(tmp_path / f"bench{suffix}", **arch)
    policy = load_policy(tmp_path / f"bench{suffix}", "cpu")
    out = policy.predict(synthetic_cloud(policy.metadata, 1000, seed=3))
    validate_output(out, policy.metadata, WS_MIN, WS_MAX)


def test_full_benchmark_network_size():
    n = sum(p.numel() for p in bench.BenchmarkPolicy().parameters())
    assert 5e6 <= n <= 15e6


def _rewrite_zip(src: Path, dst: Path, replace: dict[str, bytes]) -> None:
    """Copy a zip, replacing entries by their name below the archive's top folder."""
    with zipfile.ZipFile(src) as zin, zipfile.ZipFile(dst, "w") as zout:
        for info in zin.infolist():
            rel = info.filename.split("/", 1)[1]
            zout.writestr(info.filename, replace.get(rel, zin.read(info)))


def _forge(src: Path, dst: Path, replace: dict[str, bytes]) -> None:
    """Replace entries and re-sign the metadata with the new content hash (a deliberate forgery)."""
    _rewrite_zip(src, dst, replace)
    with zipfile.ZipFile(dst) as zf:
        top = zf.namelist()[0].split("/")[0]
        meta = json.loads(zf.read(f"{top}/extra/{METADATA_ENTRY}"))
    meta["content_hash"] = content_hash_of(dst)
    _rewrite_zip(
        dst, dst.with_suffix(".tmp"), {f"extra/{METADATA_ENTRY}": json.dumps(meta).encode()}
    )
    dst.with_suffix(".tmp").replace(dst)


def test_pt2_with_pickled_weights_is_refused_before_torch_loads_it(ref_files, tmp_path):
    with zipfile.ZipFile(ref_files / "book.pt2") as zf:
        top = zf.namelist()[0].split("/")[0]
        cfg = json.loads(zf.read(f"{top}/data/weights/model_weights_config.json"))
    next(iter(cfg["config"].values()))["use_pickle"] = True
    replace = {"data/weights/model_weights_config.json": json.dumps(cfg).encode()}
    _rewrite_zip(ref_files / "book.pt2", tmp_path / "edited.pt2", replace)
    with pytest.raises(PolicyError, match="edited.pt2: key 'content_hash'.*does not match"):
        load_policy(tmp_path / "edited.pt2", "cpu")
    _forge(ref_files / "book.pt2", tmp_path / "pickled.pt2", replace)
    with pytest.raises(PolicyError, match="pickled.pt2.*stored as a pickled object"):
        load_policy(tmp_path / "pickled.pt2", "cpu")


def test_pt2_with_a_malicious_sample_input_is_never_unpickled(ref_files, tmp_path):
    evil = io.BytesIO()
    torch.save((_Boom(tmp_path / "UNPICKLED"),), evil)
    replace = {"data/sample_inputs/model.pt": evil.getvalue()}
    _forge(ref_files / "book.pt2", tmp_path / "evil.pt2", replace)
    with pytest.raises(
        PolicyError, match="evil.pt2: data/sample_inputs/model.pt is not a plain-tensor pickle"
    ):
        load_policy(tmp_path / "evil.pt2", "cpu")
    assert not (tmp_path / "UNPICKLED").exists()


@pytest.mark.parametrize("variant", ["unreachable", "colliding"])
def test_fail_closed_variants_head_for_their_goal_inside_their_crop_box(tmp_path, variant):
    meta = ref.build_reference_policy(tmp_path / f"{variant}.pt", variant)
    policy = load_policy(tmp_path / f"{variant}.pt", "cpu")
    out = policy.predict(scene_cloud((0.0, 0.1, 0.2)))
    obs = meta.observation
    validate_output(out, meta, np.array(obs.crop_min_m), np.array(obs.crop_max_m))
    goal = np.array(ref.GOALS_WORLD_M[variant])
    dist = np.linalg.norm(out.obj_pose9[:, :3] - goal, axis=1)
    assert np.all(np.diff(dist) <= 1e-6) and dist[-1] < dist[0] - 0.1  # heads for the goal, never away
    assert obs.crop_min_m[2] < goal[2] < obs.crop_max_m[2]


def test_no_object_falls_back_to_the_highest_points(ref_files):
    policy = load_policy(ref_files / "book.pt", "cpu")
    cloud = scene_cloud((0.0, 0.1, 0.2))[:2950]  # table and spheres only, no blue box
    grey_top = np.c_[np.tile([0.3, 0.2, 0.4], (16, 1)), np.full((16, 3), 0.5)].astype(np.float32)
    out = policy.predict(np.concatenate([cloud, grey_top]))
    p0 = out.obj_pose9[0, :3]
    np.testing.assert_allclose(p0, [0.3, 0.2, 0.4], atol=1e-5)
    assert np.all(np.isfinite(out.obj_pose9))
