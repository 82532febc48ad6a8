"""Typed, versioned bus messages (DESIGN §4). Wire layout: docs/protocol.md.

Each message class has ``TYPE`` (the envelope's type string) and ``SPEC`` (field validators);
``encode()`` gives bytes, ``Cls.decode(payload)`` validates and raises DecodeError on any
wrong version, type, field, shape, dtype or non-finite value.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, ClassVar

import numpy as np

from agrt.bus.codec import pack, unpack
from agrt.bus.schema import Arr, Bool, Float, FloatMap, Int, Str, StrList, check_fields
from agrt.errors import DecodeError

ARM_MODES = ("disabled", "idle", "tracking", "stopping", "holding", "fault", "estop")
I64 = Int(lo=0, hi=2**63 - 1)


class Message:
    TYPE: ClassVar[str]
    SPEC: ClassVar[dict[str, Any]]

    def encode(self) -> bytes:
        # A dataclass instance's __dict__ holds its fields in declaration order (no slots here):
        # the same map as iterating fields(), without its per-call cost on the 500 Hz paths.
        return pack(self.TYPE, dict(self.__dict__))

    @classmethod
    def decode(cls, payload: bytes | bytearray | memoryview):
        body = unpack(bytes(payload), cls.TYPE)
        return cls(**check_fields(body, cls.SPEC, cls.TYPE))


@dataclass
class Setpoint(Message):
    """One joint command for one arm. Never apply after ``deadline_ns``; ``seq`` increases."""

    TYPE = "setpoint"
    SPEC = {
        "arm": Str(max_len=64),
        "seq": I64,
        "t_ns": I64,  # the time this commanded state is for (bus time base, ns)
        "deadline_ns": I64,  # must not be applied after this time
        "q_rad": Arr("f", ("n",)),
        "dq_rad_s": Arr("f", ("n",)),
        "ddq_rad_s2": Arr("f", ("n",)),
        "gripper_m": Float(lo=0.0, hi=0.3, optional=True),  # None: no gripper command
        "plan_id": Int(lo=-1),
    }
    arm: str
    seq: int
    t_ns: int
    deadline_ns: int
    q_rad: np.ndarray
    dq_rad_s: np.ndarray
    ddq_rad_s2: np.ndarray
    gripper_m: float | None = None
    plan_id: int = -1


@dataclass
class ArmState(Message):
    """Driver state at ``t_ns`` (measurement time)."""

    TYPE = "arm_state"
    SPEC = {
        "arm": Str(max_len=64),
        "seq": I64,
        "t_ns": I64,
        "q_rad": Arr("f", ("n",)),
        "dq_rad_s": Arr("f", ("n",)),
        "effort": Arr("f", ("n",)),
        "gripper_m": Float(lo=0.0, hi=0.3, optional=True),
        "mode": Str(choices=ARM_MODES),
        "faults": StrList(),
        "last_applied_seq": Int(lo=-1),
        "clamps": I64,
        "rejected": I64,
        "watchdog_trips": I64,
        "q_cmd_rad": Arr("f", ("n",), optional=True),
    }
    arm: str
    seq: int
    t_ns: int
    q_rad: np.ndarray
    dq_rad_s: np.ndarray
    effort: np.ndarray
    gripper_m: float | None
    mode: str
    faults: list[str] = field(default_factory=list)
    last_applied_seq: int = -1
    clamps: int = 0
    rejected: int = 0
    watchdog_trips: int = 0
    q_cmd_rad: np.ndarray | None = None  # (n,) the driver's last command: where a resumed stream starts


@dataclass
class DriverInfo(Message):
    """Reply of the ``info`` queryable: what the driver is and what it accepts."""

    TYPE = "driver_info"
    SPEC = {
        "arm": Str(max_len=64),
        "robot": Str(max_len=64),
        "driver_kind": Str(max_len=64),
        "joint_names": StrList(max_items=16),
        "q_min_rad": Arr("f", ("n",)),
        "q_max_rad": Arr("f", ("n",)),
        "v_max_rad_s": Arr("f", ("n",)),
        "a_max_rad_s2": Arr("f", ("n",)),
        "native_rate_hz": Float(lo=0.1, hi=10000),
        "setpoint_timeout_s": Float(lo=0.0, hi=10.0),
        "modes": StrList(),
        "has_gripper": Bool(),
    }
    arm: str
    robot: str
    driver_kind: str
    joint_names: list[str]
    q_min_rad: np.ndarray
    q_max_rad: np.ndarray
    v_max_rad_s: np.ndarray
    a_max_rad_s2: np.ndarray
    native_rate_hz: float
    setpoint_timeout_s: float
    modes: list[str]
    has_gripper: bool


CONTROL_COMMANDS = ("enable", "disable", "stop", "clear_fault", "shutdown")


@dataclass
class ControlRequest(Message):
    TYPE = "control_request"
    SPEC = {"command": Str(choices=CONTROL_COMMANDS), "reason": Str()}
    command: str
    reason: str = ""


@dataclass
class ControlReply(Message):
    TYPE = "control_reply"
    SPEC = {"ok": Bool(), "message": Str(), "mode": Str(choices=ARM_MODES)}
    ok: bool
    message: str
    mode: str


@dataclass
class EStop(Message):
    """Engaged e-stops latch in every driver until ``clear_fault``."""

    TYPE = "estop"
    SPEC = {"source": Str(max_len=128), "reason": Str(), "t_ns": I64, "engaged": Bool()}
    source: str
    reason: str
    t_ns: int
    engaged: bool = True


@dataclass
class RgbdFrame(Message):
    """A colour + depth frame from a camera (simulator RGB-D; stereo comes separately)."""

    TYPE = "rgbd_frame"
    SPEC = {
        "camera": Str(max_len=64),
        "seq": I64,
        "t_exposure_ns": I64,
        "K": Arr("f", (3, 3)),
        "rgb": Arr("u", ("h", "w", 3)),
        "depth_m": Arr("f", ("h", "w")),  # 0 = no depth
    }
    camera: str
    seq: int
    t_exposure_ns: int
    K: np.ndarray
    rgb: np.ndarray
    depth_m: np.ndarray


@dataclass
class StereoFrameMsg(Message):
    """A rectified stereo pair (see agrt.perception.stereo.StereoFrame)."""

    TYPE = "stereo_frame"
    SPEC = {
        "camera": Str(max_len=64),
        "seq": I64,
        "t_exposure_ns": I64,
        "K": Arr("f", (3, 3)),
        "baseline_m": Float(lo=1e-4, hi=2.0),
        "left": Arr("u", ("h", "w", 3)),
        "right": Arr("u", ("h", "w", 3)),
    }
    camera: str
    seq: int
    t_exposure_ns: int
    K: np.ndarray
    baseline_m: float
    left: np.ndarray
    right: np.ndarray


@dataclass
class StreamerCommand(Message):
    """Runtime -> streamer: ``stop`` (decelerate and hold), ``resume``, ``shutdown``."""

    TYPE = "streamer_command"
    SPEC = {"command": Str(choices=("stop", "resume", "shutdown")), "reason": Str(), "t_ns": I64}
    command: str
    reason: str
    t_ns: int


@dataclass
class StreamerStatus(Message):
    """Streamer -> everyone, at ~50 Hz: commanded state per arm and clock health."""

    TYPE = "streamer_status"
    SPEC = {
        "t_ns": I64,
        "mode": Str(choices=("waiting", "tracking", "stopping", "holding", "fault")),
        "arms": StrList(max_items=8),
        "q_cmd_rad": Arr("f", ("a", "n"), allow_nan=True),  # (arms, max dof) NaN-padded
        "dq_cmd_rad_s": Arr("f", ("a", "n"), allow_nan=True),
        "plan_id": Int(lo=-1),
        "plan_end_ns": I64,
        "faults": StrList(),
        "clock": Str(max_len=256),
        "lateness_us": FloatMap(),
        "ticks": I64,
        "overruns": I64,
        "stop_reason": Str(),  # why the arms were stopped since the last resume; "" while not
    }
    t_ns: int
    mode: str
    arms: list[str]
    q_cmd_rad: np.ndarray
    dq_cmd_rad_s: np.ndarray
    plan_id: int
    plan_end_ns: int
    faults: list[str]
    clock: str
    lateness_us: dict[str, float]
    ticks: int
    overruns: int
    stop_reason: str = ""


@dataclass
class RuntimeStatus(Message):
    """Runtime heartbeat (~20 Hz): episode state and per-stage latency summaries (ms)."""

    TYPE = "runtime_status"
    SPEC = {"t_ns": I64, "seq": I64, "state": Str(max_len=64), "message": Str(), "latency_ms": FloatMap()}
    t_ns: int
    seq: int
    state: str
    message: str
    latency_ms: dict[str, float] = field(default_factory=dict)


@dataclass
class JointPlanMsg(Message):
    """Runtime -> streamer: time-stamped joint waypoints for several arms (one atomic plan)."""

    TYPE = "joint_plan"
    SPEC = {
        "plan_id": I64,
        "t_obs_ns": I64,
        "arms": StrList(max_items=8),
        "t_ns": Arr("i", ("k",)),  # shared waypoint times
        "q_rad": Arr("f", ("a", "k", "n"), allow_nan=True),  # NaN-padded past each arm's dof
        "dof": Arr("i", ("a",)),
        "gripper_m": Arr("f", ("a", "k"), allow_nan=True),  # NaN = no change
    }
    plan_id: int
    t_obs_ns: int
    arms: list[str]
    t_ns: np.ndarray
    q_rad: np.ndarray
    dof: np.ndarray
    gripper_m: np.ndarray

    @classmethod
    def decode(cls, payload):
        msg = super().decode(payload)
        if len(msg.arms) != msg.q_rad.shape[0]:
            raise DecodeError(f"joint_plan: {len(msg.arms)} arm names but q_rad has {msg.q_rad.shape[0]}")
        for i, n in enumerate(msg.dof):
            if not 0 < n <= msg.q_rad.shape[2] or not np.all(np.isfinite(msg.q_rad[i, :, :n])):
                raise DecodeError(f"joint_plan: arm '{msg.arms[i]}' has bad dof {n} or non-finite q")
        if msg.t_ns.size and np.any(np.diff(msg.t_ns) <= 0):
            raise DecodeError("joint_plan: t_ns must be strictly increasing")
        return msg

    def arm_q(self, arm: str) -> np.ndarray:
        i = self.arms.index(arm)
        return self.q_rad[i, :, : int(self.dof[i])]

    def arm_gripper(self, arm: str) -> np.ndarray:
        return self.gripper_m[self.arms.index(arm)]
