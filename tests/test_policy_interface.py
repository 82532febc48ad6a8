"""Tests for agrt/policy/interface.py: PolicyOutput helpers and the fail-closed output check."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from agrt.errors import PolicyError
from agrt.geometry import T_to_pose9, make_T, rot_z
from agrt.policy.interface import PolicyOutput, validate_output
from agrt.policy.metadata import ObservationSpec, PolicyMetadata

T = 5
WS_MIN, WS_MAX = np.array([-0.2, -0.4, -0.03]), np.array([0.7, 0.5, 0.6])
META = PolicyMetadata(
    name="t",
    horizon=T,
    dt_s=0.1,
    termination_threshold=0.5,
    observation=ObservationSpec(
        crop_min_m=WS_MIN, crop_max_m=WS_MAX, voxel_size_m=0.005, max_points=8192, min_points=200
    ),
)


def good_output() -> PolicyOutput:
    Ts = np.stack([make_T(rot_z(0.1 * k), [0.1, 0.0, 0.1 + 0.01 * k]) for k in range(T)])
    head = np.stack([make_T(p=[0.01 * k, 0.0, 0.0]) for k in range(T)])
    return PolicyOutput(obj_pose9=T_to_pose9(Ts), head_pose9=T_to_pose9(head), terminate=0.2)


def with_(out: PolicyOutput, field: str, index, value) -> PolicyOutput:
    a = getattr(out, field).copy()
    a[index] = value
    return dataclasses.replace(out, **{field: a})


def test_good_output_passes_and_converts_to_transforms():
    out = good_output()
    validate_output(out, META, WS_MIN, WS_MAX)
    Ts = out.Ts_world_obj()
    assert Ts.shape == (T, 4, 4) and out.Ts_head0_head().shape == (T, 4, 4)
    np.testing.assert_allclose(Ts[2, :3, :3], rot_z(0.2), atol=1e-12)


@pytest.mark.parametrize(
    ("out", "match"),
    [
        (
            dataclasses.replace(good_output(), obj_pose9=np.zeros((T, 7))),
            r"obj_pose9 has shape \(5, 7\); expected \(5, 9\)",
        ),
        (
            dataclasses.replace(good_output(), head_pose9=np.zeros((T + 1, 9))),
            r"head_pose9 has shape \(6, 9\)",
        ),
        (
            with_(good_output(), "obj_pose9", (3, 1), np.nan),
            r"obj_pose9\[3, 1\] = nan is not finite",
        ),
        (
            with_(good_output(), "head_pose9", (0, 4), np.inf),
            r"head_pose9\[0, 4\] = inf is not finite",
        ),
        (
            with_(good_output(), "obj_pose9", (2, slice(3, 9)), [1, 0, 0, 2, 0, 0]),
            r"obj_pose9\[2, 3:9\].*parallel",
        ),
        (with_(good_output(), "obj_pose9", (1, slice(3, 6)), 0.0), r"obj_pose9\[1, 3:9\].*norm"),
        (
            dataclasses.replace(good_output(), terminate=1.5),
            r"terminate = 1.5 must be a probability",
        ),
        (dataclasses.replace(good_output(), terminate=float("nan")), r"terminate = nan"),
        (
            with_(good_output(), "obj_pose9", (4, 2), -0.5),
            r"obj_pose9\[4, 2\] = -0.5000 m \('z' of step 4\) is outside",
        ),
        (
            with_(good_output(), "head_pose9", (3, 0), 0.8),
            r"head_pose9\[3, 0:3\].*0.8000 m exceeds the bound 0.5",
        ),
    ],
)
def test_bad_output_is_rejected_naming_field_and_index(out, match):
    with pytest.raises(PolicyError, match=match):
        validate_output(out, META, WS_MIN, WS_MAX)


def test_head_bound_is_configurable():
    out = with_(good_output(), "head_pose9", (3, 0), 0.2)
    validate_output(out, META, WS_MIN, WS_MAX)
    with pytest.raises(PolicyError, match="exceeds the bound 0.1 m"):
        validate_output(out, META, WS_MIN, WS_MAX, head_max_translation_m=0.1)


def test_bad_workspace_box_is_rejected():
    with pytest.raises(PolicyError, match="workspace box"):
        validate_output(good_output(), META, WS_MAX, WS_MIN)
