"""Object poses -> end-effector poses (grasp transform) and relative head poses -> world."""

from __future__ import annotations

import numpy as np

from agrt.geometry import inv_T


def ee_targets(Ts_world_obj: np.ndarray, T_obj_ee: np.ndarray) -> np.ndarray:
    """``T_world_ee = T_world_obj @ T_obj_ee`` for a batch (T, 4, 4)."""
    return Ts_world_obj @ T_obj_ee


def obj_from_ee(T_world_ee: np.ndarray, T_obj_ee: np.ndarray) -> np.ndarray:
    """Inverse of the grasp transform: where the grasped object is for a given TCP pose."""
    return T_world_ee @ inv_T(T_obj_ee)


def head_targets(T_world_head_obs: np.ndarray, Ts_head0_head: np.ndarray) -> np.ndarray:
    """Relative head trajectory (in the head frame at observation time) -> world (T, 4, 4)."""
    return T_world_head_obs @ Ts_head0_head


def neck_flange_targets(Ts_world_head: np.ndarray, T_pflange_head: np.ndarray) -> np.ndarray:
    """Head poses -> perception-arm flange poses: ``T_world_pflange = T_world_head @ inv(T_pflange_head)``."""
    return Ts_world_head @ inv_T(T_pflange_head)
