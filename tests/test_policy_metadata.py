"""Tests for agrt/policy/metadata.py: strict parsing with errors naming the file and the key."""

from __future__ import annotations

import json

import pytest

from agrt.errors import PolicyError
from agrt.policy.metadata import ObservationSpec, PolicyMetadata, parse_metadata


def meta_dict(**changes) -> dict:
    meta = PolicyMetadata(
        name="m",
        horizon=20,
        dt_s=0.1,
        termination_threshold=0.5,
        observation=ObservationSpec(
            crop_min_m=(-0.2, -0.4, -0.03),
            crop_max_m=(0.7, 0.5, 0.6),
            voxel_size_m=0.005,
            max_points=8192,
            min_points=200,
        ),
    )
    d = json.loads(meta.to_json())
    d.update(changes)
    return d


def test_round_trip():
    d = meta_dict(content_hash="a" * 64, fixed_num_points=4096)
    meta = parse_metadata(json.dumps(d), "p.pt")
    assert (
        meta.horizon == 20
        and meta.output.head.frame == "head_at_obs"
        and meta.output.obj.relative is False
    )
    assert parse_metadata(meta.to_json(), "p.pt") == meta


@pytest.mark.parametrize(
    ("raw", "match"),
    [
        (b"{not json", "metadata 'agrt_meta.json' is not valid JSON"),
        (b"[1, 2]", "must be a JSON object"),
        (json.dumps(meta_dict(format_version=7)), r"key 'format_version' is 7.*\[1\]"),
        (
            json.dumps({k: v for k, v in meta_dict().items() if k != "format_version"}),
            "format_version",
        ),
        (json.dumps(meta_dict(dt_s=0)), "key 'dt_s'"),
        (json.dumps(meta_dict(horizon=0)), "key 'horizon'"),
        (json.dumps(meta_dict(termination_threshold=1.2)), "key 'termination_threshold'"),
        (json.dumps(meta_dict(content_hash="xyz")), "key 'content_hash'.*sha256"),
        (
            json.dumps(meta_dict(fixed_num_points=100)),
            r"fixed_num_points 100 must lie in \[min_points 200",
        ),
        (json.dumps(meta_dict(extra_key=1)), "key 'extra_key': unknown key"),
    ],
)
def test_invalid_metadata_names_file_and_key(raw, match):
    with pytest.raises(PolicyError, match=rf"(?s)p\.pt.*{match}"):
        parse_metadata(raw, "p.pt")


@pytest.mark.parametrize(
    ("path", "value", "key"),
    [
        (("observation", "frame"), "cam", "observation.frame"),
        (("observation", "colour"), "rgb255", "observation.colour"),
        (("observation", "crop_min_m"), [1.0, 0.0, 0.0], "observation"),
        (("output", "obj", "frame"), "mbase", "output.obj.frame"),
        (("output", "obj", "rotation"), "quat", "output.obj.rotation"),
    ],
)
def test_nested_spec_values_are_checked(path, value, key):
    d = meta_dict()
    node = d
    for p in path[:-1]:
        node = node[p]
    node[path[-1]] = value
    with pytest.raises(PolicyError, match=f"key '{key}"):
        parse_metadata(json.dumps(d), "p.pt")
