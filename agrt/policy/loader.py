"""Save and load self-describing policy files (DESIGN §3).

Model contract (both formats)::

    forward(points: Tensor[1, N, 6] float32) -> (obj: Tensor[1, T, 9],
                                                 head: Tensor[1, T, 9],
                                                 terminate: Tensor[1])

``points`` are xyz (m, ``world``) + rgb in [0, 1]; ``obj`` absolute object poses in ``world``,
``head`` head poses relative to the head at observation time, both ``[x y z | rot6d]``;
``terminate`` a probability. ``T`` is the metadata ``horizon``.

Formats: TorchScript ``.pt`` (``torch.jit.save``, loads in ~20 ms) and ``torch.export``
``.pt2`` (``torch.export.save``, ~1 s cold). Both store :data:`METADATA_ENTRY` as an extra file.
A ``.pt2`` made by :func:`export_program` accepts a dynamic point count N in [64, 65536],
unless the metadata sets ``fixed_num_points``: then exactly that many points.

Loading never unpickles arbitrary objects. The file is inspected as a zip archive first (a
random file, a zip of anything else, or a ``torch.save``'d state_dict is rejected before torch
sees it); only ``torch.jit.load`` (TorchScript's own unpickler, torch types only) and
``torch.export.load`` deserialize the program. ``torch.export.load`` itself falls back to full
unpickling for some entries (measured with torch 2.13: a crafted ``data/sample_inputs/model.pt``
runs arbitrary code), so a ``.pt2`` is scanned first and refused unless every entry it would
unpickle is plain tensors (:func:`inspect_policy`).

The loaded policy, :class:`TorchPolicy`, and :func:`synthetic_cloud` live in
:mod:`agrt.policy.torch_policy` and are re-exported here.
"""

from __future__ import annotations

import io
import json
import os
import threading
import warnings
import zipfile
from contextlib import contextmanager
from pathlib import Path

import torch

from agrt import timing
from agrt.errors import PolicyError
from agrt.policy.metadata import (
    METADATA_ENTRY,
    PolicyMetadata,
    content_hash_of,
    open_archive,
    read_policy_file,
)
from agrt.policy.torch_policy import (  # noqa: F401  (re-exported: importers use agrt.policy.loader)
    WARMUP_MAX_POINTS,
    WARMUP_RUNS,
    TorchPolicy,
    synthetic_cloud,
)

EXPORT_MIN_POINTS, EXPORT_MAX_POINTS = 64, 65536  # dynamic N range of an exported program
SUFFIX_KIND = {".pt": "torchscript", ".pt2": "export"}


@contextmanager
def quiet_jit():
    """Silence torch 2.13's TorchScript DeprecationWarnings for the enclosed calls only."""
    with warnings.catch_warnings():
        warnings.filterwarnings(
            "ignore", message=r".*torch\.jit.*deprecated", category=DeprecationWarning
        )
        yield


# ---------------------------------------------------------------- archive checks before torch


def _pt2_payloads(zf: zipfile.ZipFile, top: str, cfg: str, source: str) -> dict[str, dict]:
    try:
        entries = json.loads(zf.read(f"{top}/{cfg}"))["config"]
        if isinstance(entries, dict) and all(isinstance(v, dict) for v in entries.values()):
            return entries
    except (KeyError, TypeError, ValueError):
        pass
    raise PolicyError(f"{source}: {cfg} in the .pt2 is malformed")


def _check_pt2_model(zf: zipfile.ZipFile, top: str, rel: set[str], name: str, source: str):
    if f"data/weights/{name}.pt" in rel or f"data/constants/{name}.pt" in rel:
        raise PolicyError(f"{source}: legacy pickled weights/constants in the .pt2; re-export it")
    for cfg, prefix in (
        (f"data/weights/{name}_weights_config.json", "weight_"),
        (f"data/constants/{name}_constants_config.json", "tensor_"),
    ):
        for fqn, payload in (_pt2_payloads(zf, top, cfg, source) if cfg in rel else {}).items():
            plain = str(payload.get("path_name")).startswith(prefix)
            if payload.get("use_pickle") is not False or not plain:
                raise PolicyError(
                    f"{source}: '{fqn}' in {cfg} is stored as a pickled object; agrt loads only "
                    "plain tensors (re-export without custom or pickled constants)"
                )
    sample = f"data/sample_inputs/{name}.pt"
    if sample in rel:
        try:  # the restricted unpickler: tensors and containers only, never arbitrary objects
            torch.load(io.BytesIO(zf.read(f"{top}/{sample}")), weights_only=True)
        except Exception as e:
            raise PolicyError(
                f"{source}: {sample} is not a plain-tensor pickle ({type(e).__name__})"
            ) from None


def check_pt2_pickle_free(zf: zipfile.ZipFile, top: str, source: str) -> None:
    """Refuse a .pt2 whose loading would unpickle arbitrary objects.

    ``torch.export.load`` uses ``torch.load(weights_only=False)`` / ``pickle.loads`` for pickled
    weights or constants, legacy weight files and custom/opaque object constants, and falls back
    to it for sample inputs that the restricted unpickler refuses. ``save_policy`` writes none.
    """
    rel = {n[len(top) + 1 :] for n in zf.namelist()}
    for n in sorted(rel):
        if n.startswith("models/") and n.endswith(".json"):
            _check_pt2_model(zf, top, rel, n[len("models/") : -len(".json")], source)


def inspect_policy(path: str | Path) -> tuple[str, PolicyMetadata]:
    """All checks that need no model: archive, metadata, content hash, and (for a .pt2) that
    loading it unpickles nothing but plain tensors. Returns ``(kind, metadata)``."""
    path = Path(path)
    kind, meta = read_policy_file(path)
    if kind == "export":
        zf, top = open_archive(str(path), path)
        with zf:
            check_pt2_pickle_free(zf, top, str(path))
    return kind, meta


# ---------------------------------------------------------------- devices


def resolve_device(device: str) -> torch.device:
    """Map ``auto`` (cuda if available, else cpu), ``cpu``, ``cuda``, ``cuda:N`` to a device."""
    if device == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    try:
        dev = torch.device(device)
    except (RuntimeError, TypeError):
        dev = None
    if dev is None or dev.type not in ("cpu", "cuda"):
        raise PolicyError(
            f"device {device!r} is not supported; use 'auto', 'cpu', 'cuda' or 'cuda:N'"
        )
    if dev.type == "cuda":
        if not torch.cuda.is_available():
            raise PolicyError(
                f"device {device!r} requested but CUDA is not available "
                f"(torch {torch.__version__}); use device='cpu' or 'auto'"
            )
        if dev.index is not None and dev.index >= torch.cuda.device_count():
            raise PolicyError(f"device {device!r}: only {torch.cuda.device_count()} CUDA device(s)")
    return dev


# ---------------------------------------------------------------- saving


def export_program(module: torch.nn.Module, meta: PolicyMetadata) -> torch.export.ExportedProgram:
    """torch.export a module: dynamic N in [64, 65536], or static ``fixed_num_points``."""
    example = torch.from_numpy(synthetic_cloud(meta)).unsqueeze(0)  # (1, N, 6)
    dynamic = None
    if meta.fixed_num_points is None:
        dynamic = ({1: torch.export.Dim("N", min=EXPORT_MIN_POINTS, max=EXPORT_MAX_POINTS)},)
    return torch.export.export(module.eval(), (example,), dynamic_shapes=dynamic)


def serialize_program(program, kind: str, f, extra: dict[str, str]) -> None:
    """Write a TorchScript module or an ExportedProgram to ``f`` with ``extra`` archive entries
    (also used for stereo models, agrt.perception.depth)."""
    if kind == "torchscript":
        with quiet_jit():
            torch.jit.save(program, f, _extra_files=extra)
    else:
        torch.export.save(program, f, extra_files=extra)


def _as_program(module_or_program, kind: str, meta: PolicyMetadata, path: Path):
    is_ep = isinstance(module_or_program, torch.export.ExportedProgram)
    if kind == "export":
        return module_or_program if is_ep else export_program(module_or_program, meta)
    if is_ep:
        raise PolicyError(f"{path}: an ExportedProgram is saved as .pt2, not as TorchScript .pt")
    if isinstance(module_or_program, torch.jit.ScriptModule):
        return module_or_program
    with quiet_jit():
        return torch.jit.script(module_or_program.eval())


def save_policy(module_or_program, path: str | Path, metadata: PolicyMetadata) -> PolicyMetadata:
    """Save a module / ScriptModule (``.pt``) or module / ExportedProgram (``.pt2``) with metadata.

    The format follows the suffix. Fills ``content_hash`` and returns the stored metadata.
    """
    path = Path(path)
    kind = SUFFIX_KIND.get(path.suffix)
    if kind is None:
        raise PolicyError(f"{path}: policy files end in {sorted(SUFFIX_KIND)}, got '{path.suffix}'")
    program = _as_program(module_or_program, kind, metadata, path)
    bare = io.BytesIO()
    serialize_program(program, kind, bare, {})
    digest = content_hash_of(io.BytesIO(bare.getvalue()))
    meta = PolicyMetadata.model_validate({**metadata.model_dump(), "content_hash": digest})
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = str(
        path.with_name(f".{path.stem}.tmp-{os.getpid()}-{threading.get_ident()}{path.suffix}")
    )
    try:
        with open(tmp, "wb") as f:  # a file object: the archive's top folder is "archive"
            serialize_program(program, kind, f, {METADATA_ENTRY: meta.to_json()})
        if content_hash_of(tmp, tmp) != digest:
            raise PolicyError(f"{path}: serialization is not deterministic; content hash differs")
        os.replace(tmp, path)
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)
    return meta


# ---------------------------------------------------------------- loading


def load_program(path: Path, kind: str, dev: torch.device):
    """Load a checked archive (torchscript | export) onto ``dev``; PolicyError on failure."""
    try:
        if kind == "torchscript":
            with quiet_jit():
                return torch.jit.load(str(path), map_location=dev).eval()
        ep = torch.export.load(str(path))
        if dev.type != "cpu":
            from torch.export.passes import move_to_device_pass

            ep = move_to_device_pass(ep, dev)
        return ep.module()
    except Exception as e:  # torch raises many types; any failure here means "not loadable"
        raise PolicyError(
            f"{path}: torch could not load the {kind} program: {type(e).__name__}: {e}"
        ) from None


def load_policy(
    path: str | Path, device: str = "auto", resample_to_fixed: bool = False
) -> TorchPolicy:
    """Load, verify (archive, metadata, hash) and warm up a policy file; returns a :class:`Policy`.

    ``resample_to_fixed``: for a fixed-shape program, pad/subsample clouds to its point count
    instead of rejecting them (see :meth:`TorchPolicy.predict`).
    """
    t0 = timing.perf_s()
    path = Path(path)
    kind, meta = inspect_policy(path)
    dev = resolve_device(device)
    program = load_program(path, kind, dev)
    policy = TorchPolicy(
        program, meta, dev, source=str(path), kind=kind, resample_to_fixed=resample_to_fixed
    )
    policy.warm_up()
    policy.load_ms = (timing.perf_s() - t0) * 1e3
    return policy
