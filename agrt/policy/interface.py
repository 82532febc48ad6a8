"""The policy interface the runtime talks to, and the output checks it runs before any motion.

A :class:`Policy` maps one world-frame point cloud to one chunk (DESIGN §3, §6):

- input ``points_xyzrgb`` ``(N, 6)`` float32: xyz in metres in ``world``, rgb in [0, 1];
- output :class:`PolicyOutput`: ``obj_pose9`` ``(T, 9)`` absolute object poses in ``world``,
  ``head_pose9`` ``(T, 9)`` head poses relative to the head at observation time
  (``T_world_head_k = T_world_head(t_obs) @ T_head0_head_k``), ``terminate`` in [0, 1].
  Step ``k`` (0-based row ``k``) is due at ``t_obs + (k + 1) * dt_s``.

:func:`validate_output` is the fail-closed gate: anything that is not a well-formed, finite,
in-workspace chunk is a :class:`PolicyError` naming the field, the index and the value.
"""

from __future__ import annotations

import abc
from dataclasses import dataclass

import numpy as np

from agrt.geometry import pose9_to_T
from agrt.errors import PolicyError
from agrt.policy.metadata import PolicyMetadata

HEAD_MAX_TRANSLATION_M = 0.5  # default bound on |head translation| within one chunk
ROT6D_MIN_NORM = 1e-3  # each rot6d column must be at least this long
ROT6D_MIN_SIN = 0.05  # sin of the angle between the two columns (~2.9 deg) below = degenerate


@dataclass(frozen=True)
class PolicyOutput:
    """One chunk. Arrays are float64; rows are steps k = 1..T."""

    obj_pose9: np.ndarray  # (T, 9) [x y z | rot6d], absolute in world
    head_pose9: np.ndarray  # (T, 9) [x y z | rot6d], relative to the head at t_obs
    terminate: float  # probability in [0, 1]

    def Ts_world_obj(self) -> np.ndarray:
        """Object poses in world, (T, 4, 4)."""
        return pose9_to_T(self.obj_pose9)

    def Ts_head0_head(self) -> np.ndarray:
        """Head poses relative to the head pose at observation time, (T, 4, 4)."""
        return pose9_to_T(self.head_pose9)


class Policy(abc.ABC):
    """A loaded policy. Implementations: local torch (:class:`TorchPolicy`), remote (bus)."""

    @property
    @abc.abstractmethod
    def metadata(self) -> PolicyMetadata:
        """The validated metadata of the policy file."""

    @abc.abstractmethod
    def predict(self, points_xyzrgb: np.ndarray) -> PolicyOutput:
        """One inference on a cloud (N, 6) float32 in world; raises PolicyError on bad input."""

    @property
    def last_inference_ms(self) -> float:
        """Wall time of the last :meth:`predict` in ms (NaN before the first)."""
        return float("nan")


def _check_shape(name: str, a: np.ndarray, T: int) -> None:
    if not isinstance(a, np.ndarray) or a.shape != (T, 9):
        shape = getattr(a, "shape", type(a).__name__)
        raise PolicyError(
            f"policy output {name} has shape {shape}; expected ({T}, 9) (horizon T={T})"
        )
    if not np.issubdtype(a.dtype, np.floating):
        raise PolicyError(f"policy output {name} has dtype {a.dtype}; expected a float array")


def _check_finite(name: str, a: np.ndarray) -> None:
    bad = np.argwhere(~np.isfinite(a))
    if len(bad):
        k, j = (int(i) for i in bad[0])
        raise PolicyError(
            f"policy output {name}[{k}, {j}] = {a[k, j]} is not finite "
            f"({len(bad)} non-finite value(s)); the chunk is rejected"
        )


def _check_rot6d(name: str, a: np.ndarray) -> None:
    c1, c2 = a[:, 3:6], a[:, 6:9]  # (T, 3) first and second column of R
    n1, n2 = np.linalg.norm(c1, axis=1), np.linalg.norm(c2, axis=1)  # (T,)
    short = np.flatnonzero(np.minimum(n1, n2) < ROT6D_MIN_NORM)
    if len(short):
        k = int(short[0])
        raise PolicyError(
            f"policy output {name}[{k}, 3:9] = {a[k, 3:9].tolist()} has a rot6d column of norm "
            f"< {ROT6D_MIN_NORM}; rotation is undefined"
        )
    sin = np.linalg.norm(np.cross(c1, c2), axis=1) / (n1 * n2)  # (T,)
    flat = np.flatnonzero(sin < ROT6D_MIN_SIN)
    if len(flat):
        k = int(flat[0])
        raise PolicyError(
            f"policy output {name}[{k}, 3:9] = {a[k, 3:9].tolist()}: rot6d columns are (nearly) "
            f"parallel (sin {sin[k]:.3g} < {ROT6D_MIN_SIN}); rotation is undefined"
        )


def _check_workspace(obj_pose9: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> None:
    p = obj_pose9[:, :3]  # (T, 3) world
    outside = np.argwhere((p < lo) | (p > hi))
    if len(outside):
        k, j = (int(i) for i in outside[0])
        raise PolicyError(
            f"policy output obj_pose9[{k}, {j}] = {p[k, j]:.4f} m ('{'xyz'[j]}' of step {k}) "
            "is outside "
            f"the workspace [{lo[j]:.4f}, {hi[j]:.4f}] m; the chunk is rejected"
        )


def _check_head_translation(head_pose9: np.ndarray, bound_m: float) -> None:
    dist_m = np.linalg.norm(head_pose9[:, :3], axis=1)  # (T,)
    far = np.flatnonzero(dist_m > bound_m)
    if len(far):
        k = int(far[0])
        raise PolicyError(
            f"policy output head_pose9[{k}, 0:3] = {head_pose9[k, :3].tolist()}: relative head "
            f"translation {dist_m[k]:.4f} m exceeds the bound {bound_m} m per chunk"
        )


def validate_output(
    out: PolicyOutput,
    meta: PolicyMetadata,
    workspace_min: np.ndarray,
    workspace_max: np.ndarray,
    head_max_translation_m: float = HEAD_MAX_TRANSLATION_M,
) -> None:
    """Reject a chunk that must not move anything. ``workspace_*`` (3,) m, world frame."""
    lo = np.asarray(workspace_min, dtype=float).reshape(-1)
    hi = np.asarray(workspace_max, dtype=float).reshape(-1)
    if lo.shape != (3,) or hi.shape != (3,) or not np.all(lo < hi):
        raise PolicyError(f"workspace box must be (3,) with min < max, got min {lo} max {hi}")
    T = meta.horizon
    for name, a in (("obj_pose9", out.obj_pose9), ("head_pose9", out.head_pose9)):
        _check_shape(name, a, T)
        _check_finite(name, a)
        _check_rot6d(name, a)
    term = out.terminate
    if not isinstance(term, (float, int, np.floating)) or not 0.0 <= float(term) <= 1.0:
        raise PolicyError(f"policy output terminate = {term!r} must be a probability in [0, 1]")
    _check_workspace(out.obj_pose9, lo, hi)
    _check_head_translation(out.head_pose9, head_max_translation_m)
