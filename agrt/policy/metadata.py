"""Policy metadata: the JSON entry ``agrt_meta.json`` stored inside every policy file (DESIGN §3).

The entry makes a policy file self-describing. The runtime reads it before it loads the model
and refuses to arm when any field is missing, unknown, out of range or of another format
version. Frames and units:

- ``observation``: the cloud the model expects, xyz in metres in ``world`` inside the crop box,
  colour ``rgb01`` (rgb in [0, 1]), voxel-downsampled to ``voxel_size_m``, between
  ``min_points`` and ``max_points`` points.
- ``output.obj``: absolute object poses in ``world``; ``output.head``: head poses relative to
  the head pose at observation time (``head_at_obs``); both ``[x y z | rot6d]``.
- ``content_hash``: sha256 (hex) of the serialized model program without the metadata: over
  the archive's entries in name order, each fed as ``name + b"\\0" + size (8 bytes, little
  endian) + bytes``, names without the archive's top folder, leaving out ``extra/*`` (the
  metadata) and ``.data/serialization_id`` (torch derives it from all entries, extras included).
  It detects a changed or swapped model; it is not a signature.
"""

from __future__ import annotations

import hashlib
import json
import math
import re
import zipfile
from pathlib import Path
from typing import Literal

from pydantic import Field, ValidationError, field_validator, model_validator

from agrt.config.load import StrictModel, format_validation_error
from agrt.errors import PolicyError

METADATA_ENTRY = "agrt_meta.json"
FORMAT_VERSION = 1
SUPPORTED_FORMAT_VERSIONS = (1,)
_HEX64 = re.compile(r"^[0-9a-f]{64}$")
_UNHASHED = (".data/serialization_id",)

Vec3 = tuple[float, float, float]


class ObservationSpec(StrictModel):
    """The point cloud the model was trained on."""

    frame: Literal["world"] = "world"
    crop_min_m: Vec3  # (3,) world
    crop_max_m: Vec3  # (3,) world
    voxel_size_m: float = Field(gt=0.0)
    max_points: int = Field(ge=1)
    min_points: int = Field(ge=1)
    colour: Literal["rgb01"] = "rgb01"

    @model_validator(mode="after")
    def _consistent(self) -> ObservationSpec:
        lo, hi = self.crop_min_m, self.crop_max_m
        if not all(math.isfinite(v) for v in lo + hi):
            raise ValueError(f"crop box must be finite, got min {lo} max {hi}")
        if not all(a < b for a, b in zip(lo, hi)):
            raise ValueError(f"crop_min_m {lo} must be below crop_max_m {hi} on every axis")
        if self.min_points > self.max_points:
            raise ValueError(f"min_points {self.min_points} > max_points {self.max_points}")
        return self


class ObjOutputSpec(StrictModel):
    """Object trajectory: absolute poses in ``world``."""

    frame: Literal["world"] = "world"
    relative: Literal[False] = False
    rotation: Literal["rot6d"] = "rot6d"


class HeadOutputSpec(StrictModel):
    """Head trajectory: poses relative to the head pose at observation time."""

    frame: Literal["head_at_obs"] = "head_at_obs"
    relative: Literal[True] = True
    rotation: Literal["rot6d"] = "rot6d"


class OutputSpec(StrictModel):
    obj: ObjOutputSpec = ObjOutputSpec()
    head: HeadOutputSpec = HeadOutputSpec()


class PolicyMetadata(StrictModel):
    """Everything the runtime must know about a policy before it runs it."""

    format_version: int = FORMAT_VERSION
    name: str = Field(min_length=1)
    horizon: int = Field(ge=1)  # T, steps per chunk
    dt_s: float = Field(gt=0.0)  # step k is due at t_obs + k * dt_s
    observation: ObservationSpec
    output: OutputSpec = OutputSpec()
    termination_threshold: float = Field(ge=0.0, le=1.0)
    fixed_num_points: int | None = None  # set when exported for exactly this many points
    content_hash: str | None = None  # filled by save_policy; required by load_policy
    producer: str = ""

    @field_validator("format_version")
    @classmethod
    def _supported_version(cls, v: int) -> int:
        if v not in SUPPORTED_FORMAT_VERSIONS:
            raise ValueError(
                f"format_version {v} is not supported; supported: {SUPPORTED_FORMAT_VERSIONS}"
            )
        return v

    @field_validator("dt_s", "termination_threshold")
    @classmethod
    def _finite(cls, v: float) -> float:
        if not math.isfinite(v):
            raise ValueError(f"must be finite, got {v}")
        return v

    @field_validator("content_hash")
    @classmethod
    def _hex(cls, v: str | None) -> str | None:
        if v is not None and not _HEX64.match(v):
            raise ValueError("must be 64 lowercase hex digits (sha256)")
        return v

    @model_validator(mode="after")
    def _fixed_in_range(self) -> PolicyMetadata:
        k, obs = self.fixed_num_points, self.observation
        if k is not None and not obs.min_points <= k <= obs.max_points:
            raise ValueError(
                f"fixed_num_points {k} must lie in [min_points {obs.min_points}, "
                f"max_points {obs.max_points}]"
            )
        return self

    def to_json(self) -> str:
        return json.dumps(self.model_dump(mode="json"), indent=2, sort_keys=True)


def parse_metadata(raw: bytes | str, source: str) -> PolicyMetadata:
    """Parse and validate the JSON metadata of the policy file ``source`` (named in errors)."""
    try:
        data = json.loads(raw)
    except (json.JSONDecodeError, UnicodeDecodeError) as e:
        raise PolicyError(f"{source}: metadata '{METADATA_ENTRY}' is not valid JSON: {e}") from None
    if not isinstance(data, dict):
        raise PolicyError(
            f"{source}: metadata '{METADATA_ENTRY}' must be a JSON object, "
            f"got {type(data).__name__}"
        )
    version = data.get("format_version", "missing")
    if type(version) is not int or version not in SUPPORTED_FORMAT_VERSIONS:  # checked first:
        raise PolicyError(  # another version may lay out every other key differently
            f"{source}: key 'format_version' is {version!r}; this agrt reads "
            f"format_version {list(SUPPORTED_FORMAT_VERSIONS)}"
        )
    try:
        return PolicyMetadata.model_validate(data)
    except ValidationError as e:
        raise PolicyError(format_validation_error(f"{source}: invalid policy metadata '{METADATA_ENTRY}'", e)) from None


# ---------------------------------------------------------------- the archive that carries it
# A policy file is a torch zip archive with one top folder (its name varies). It is read here
# with zipfile only: nothing is unpickled and no model is built.


def open_archive(source: str, f) -> tuple[zipfile.ZipFile, str]:
    """Open ``f`` (path or file object) as a zip and return it with its top folder name."""
    try:
        zf = zipfile.ZipFile(f)
        names = zf.namelist()
    except (zipfile.BadZipFile, OSError, ValueError) as e:
        raise PolicyError(
            f"{source}: not a policy archive (not a torch zip archive: {e})"
        ) from None
    tops = {n.split("/", 1)[0] for n in names}
    if len(tops) != 1 or not all("/" in n for n in names):
        zf.close()
        raise PolicyError(f"{source}: not a policy archive (zip without one torch archive folder)")
    return zf, tops.pop()


def _archive_kind(source: str, rel_names: set[str]) -> str:
    if "archive_format" in rel_names and "models/model.json" in rel_names:
        return "export"
    if "constants.pkl" in rel_names and any(n.startswith("code/") for n in rel_names):
        return "torchscript"
    if "data.pkl" in rel_names:
        raise PolicyError(
            f"{source}: a torch.save() pickle (e.g. a state_dict), not a policy program; "
            "export the model with save_policy (TorchScript .pt or torch.export .pt2)"
        )
    raise PolicyError(f"{source}: not a policy archive (no TorchScript or torch.export program)")


def _hash_entries(zf: zipfile.ZipFile, top: str) -> str:
    h = hashlib.sha256()
    for info in sorted(zf.infolist(), key=lambda i: i.filename):
        rel = info.filename[len(top) + 1 :]
        if rel.startswith("extra/") or rel in _UNHASHED or info.is_dir():
            continue
        h.update(rel.encode() + b"\0" + info.file_size.to_bytes(8, "little"))
        with zf.open(info) as fh:
            for chunk in iter(lambda: fh.read(1 << 20), b""):
                h.update(chunk)
    return h.hexdigest()


def content_hash_of(f, source: str = "<bytes>") -> str:
    """``content_hash`` of a policy archive (path or file object); see the module docstring."""
    zf, top = open_archive(source, f)
    with zf:
        return _hash_entries(zf, top)


def read_policy_file(path: str | Path) -> tuple[str, PolicyMetadata]:
    """Check that ``path`` is a policy archive with valid metadata and a matching content hash.

    Returns ``(kind, metadata)``, kind ``"torchscript"`` or ``"export"``.
    """
    path = Path(path)
    if not path.is_file():
        raise PolicyError(f"{path}: policy file not found")
    zf, top = open_archive(str(path), path)
    with zf:
        rel = {n[len(top) + 1 :] for n in zf.namelist()}
        kind = _archive_kind(str(path), rel)
        if f"extra/{METADATA_ENTRY}" not in rel:
            raise PolicyError(
                f"{path}: {kind} program without agrt metadata (no extra file "
                f"'{METADATA_ENTRY}'); save it with agrt.policy.loader.save_policy"
            )
        meta = parse_metadata(zf.read(f"{top}/extra/{METADATA_ENTRY}"), str(path))
        actual = _hash_entries(zf, top)
    if meta.content_hash is None:
        raise PolicyError(f"{path}: key 'content_hash' is missing from the metadata")
    if meta.content_hash != actual:
        raise PolicyError(
            f"{path}: key 'content_hash' {meta.content_hash} does not match the model program "
            f"(sha256 {actual}); the file was modified after it was saved"
        )
    return kind, meta
