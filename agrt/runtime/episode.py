"""Episode states and the report an episode leaves behind (JSON, for people and tests)."""

from __future__ import annotations

import json
from collections import Counter
from dataclasses import asdict, dataclass, field
from enum import Enum
from pathlib import Path

import numpy as np


class State(str, Enum):
    CONNECT = "connect"
    ARM = "arm"
    CALIBRATE = "calibrate"
    PREFLIGHT = "preflight"
    HOME = "home"
    PRE_GRASP = "pre_grasp"
    MOTION = "motion"
    TERMINATE = "terminate"
    HOLD = "hold"
    DONE = "done"
    ABORTED = "aborted"


@dataclass
class ChunkRecord:
    """One plan sent to the streamer, with what it was meant to achieve (world frame)."""

    plan_id: int
    kind: str  # home | pre_grasp | policy
    sent_ns: int
    t_obs_ns: int
    outcome: str
    t_ns: list[int]
    ee_pose9: list[list[float]]  # manip TCP targets, [x y z rot6d]
    obj_pose9: list[list[float]]  # policy object targets (policy chunks only)
    pflange_pose9: list[list[float]]  # neck flange targets (policy chunks only)
    neck_clipped_from: int | None = None
    q_rad: dict = field(default_factory=dict)  # role -> (K, n) planned joint waypoints
    obj_step0_pose9: list[float] = field(default_factory=list)  # policy step 0 (due at t_obs)


@dataclass
class EpisodeReport:
    robot: str
    rig: str
    policy: str
    outcome: str = "running"  # terminated | aborted | interrupted | timeout
    reason: str = ""
    states: list[tuple[str, int]] = field(default_factory=list)
    inferences: int = 0
    chunks_executed: int = 0
    chunks_clipped: int = 0
    chunks_rejected: int = 0
    rejections: list[str] = field(default_factory=list)
    stops: list[tuple[int, str]] = field(default_factory=list)  # (t_ns, reason) of every streamer stop
    skipped: Counter = field(default_factory=Counter)
    termination_p: list[float] = field(default_factory=list)
    latency: dict = field(default_factory=dict)
    latency_model: dict = field(default_factory=dict)  # LatencyModel.describe()
    clock: dict = field(default_factory=dict)  # "wall" or the simulated clock's run summary
    calibration: dict = field(default_factory=dict)
    streamer: dict = field(default_factory=dict)
    chunks: list[ChunkRecord] = field(default_factory=list)

    def to_json(self) -> str:
        d = asdict(self)
        d["skipped"] = dict(self.skipped)
        return json.dumps(d, indent=1, default=_np_default)

    def save(self, path: Path) -> None:
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(self.to_json())


def _np_default(o):
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, (np.integer, np.floating)):
        return o.item()
    raise TypeError(type(o).__name__)


def load_report(path: Path) -> dict:
    return json.loads(Path(path).read_text())
