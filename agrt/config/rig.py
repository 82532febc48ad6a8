"""Rig config: which arms, where they stand, the camera, spheres, scene and task.

Frames (DESIGN §1): ``world`` is the table frame of the three spheres (origin at sphere b1,
z up, table top at z = -radius). Every pose here is ``T_world_<x>`` unless its name says so.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from pydantic import Field, PrivateAttr, field_validator, model_validator

from agrt.config.calibration import CalibrationConfig
from agrt.config.load import REPO_ROOT, Pose, StrictModel, load_yaml_model
from agrt.errors import ConfigError

RIGS_DIR = REPO_ROOT / "configs" / "rigs"

Vec3 = tuple[float, float, float]


class BusConfig(StrictModel):
    """zenoh settings. Default: peer mode on loopback, scouting off (DESIGN §4)."""

    rig_id: str = Field(default="rig0", pattern=r"^[A-Za-z0-9_\-]+$")
    # Every process listens on its own loopback port and connects to all the others'
    # (explicit full mesh: gossip is off). Port 0 = pick a free one.
    host: str = "127.0.0.1"
    base_port: int = Field(default=7447, ge=1024, le=65000)
    max_clock_skew_s: float = Field(default=0.005, gt=0, le=1.0)


class ArmPlacement(StrictModel):
    robot: str
    T_world_base: Pose = Field(default_factory=Pose)


class PerceptionArm(ArmPlacement):
    """The neck. ``T_world_base`` is nominal until calibration replaces it."""

    T_pflange_head: Pose = Field(default_factory=Pose)
    T_head_cam: Pose = Field(default_factory=Pose)
    # Neck configuration that shows all three spheres, used for the first-frame calibration
    # (the home pose looks past them). None: calibrate wherever the neck is.
    q_calib_rad: list[float] | None = None
    # Drop cloud points inside the arms' collision shapes (inflated by the margin) at exposure
    # time; the grasped object is kept.
    remove_robot_points: bool = True
    robot_point_margin_m: float = Field(default=0.01, ge=0.0, le=0.1)
    # Merge the world clouds of the last K frames (all in world: the camera pose of each frame
    # is known). 1 = off; a carried object smears over K frames, so the default task keeps 1.
    fuse_frames: int = Field(default=1, ge=1, le=30)


class CameraConfig(StrictModel):
    name: str = Field(default="head", pattern=r"^[A-Za-z0-9_\-]+$")
    kind: str = Field(default="stereo", pattern="^(stereo|sim_rgbd)$")  # sim_rgbd: simulator shortcut
    baseline_m: float = Field(default=0.063, gt=0.0, le=1.0)  # ZED Mini
    width_px: int = Field(default=672, ge=16, le=4096)
    height_px: int = Field(default=376, ge=16, le=4096)
    fx_px: float = Field(default=360.0, gt=0)
    fy_px: float = Field(default=360.0, gt=0)
    cx_px: float = Field(default=336.0, gt=0)
    cy_px: float = Field(default=188.0, gt=0)
    rate_hz: float = Field(default=10.0, gt=0, le=120)
    latency_s: float = Field(default=0.0, ge=0, le=0.5)  # exposure -> host arrival, measured
    depth_min_m: float = Field(default=0.2, gt=0)
    depth_max_m: float = Field(default=2.0, gt=0)
    max_frame_age_s: float = Field(default=0.5, gt=0, le=5.0)

    def K(self) -> np.ndarray:
        return np.array([[self.fx_px, 0, self.cx_px], [0, self.fy_px, self.cy_px], [0, 0, 1.0]])


class DepthConfig(StrictModel):
    """Stereo depth estimator (agrt.perception.depth): ``sgbm`` (default), ``bm`` or ``torch``."""

    kind: str = "sgbm"
    params: dict = Field(default_factory=dict)  # passed to the estimator, validated there


class GateConfig(StrictModel):
    """Perception quality gates: below them the step is skipped (no motion) and counted."""

    min_valid_ratio: float = Field(default=0.2, ge=0.0, le=1.0)  # depth pixels with a value
    max_head_speed_m_s: float = Field(default=0.5, gt=0.0, le=5.0)  # camera speed at exposure
    max_head_rate_rad_s: float = Field(default=1.5, gt=0.0, le=20.0)


class SphereConfig(StrictModel):
    radius_m: float = Field(default=0.02, gt=0.005, le=0.2)
    colour_rgb: Vec3 = (1.0, 0.45, 0.0)
    # Nominal centres b0, b1, b2 in world (b1 is the origin); also where the simulator puts them.
    centres_world_m: tuple[Vec3, Vec3, Vec3] = ((0.0, 0.18, 0.0), (0.0, 0.0, 0.0), (0.25, 0.0, 0.0))


class BoxObstacle(StrictModel):
    name: str
    pose: Pose = Field(default_factory=Pose)  # T_world_box, at the box centre
    size_m: Vec3
    colour_rgb: Vec3 = (0.6, 0.6, 0.6)

    @field_validator("size_m")
    @classmethod
    def _positive(cls, v):
        if min(v) <= 0:
            raise ValueError(f"all sizes must be > 0 m, got {v}")
        return v


class WorkspaceConfig(StrictModel):
    """Crop box for the policy's cloud and bounds for predicted object positions (world, m)."""

    min_m: Vec3 = (-0.2, -0.4, -0.03)
    max_m: Vec3 = (0.7, 0.5, 0.6)

    @model_validator(mode="after")
    def _ordered(self):
        if not all(a < b for a, b in zip(self.min_m, self.max_m)):
            raise ValueError(f"workspace min {self.min_m} must be < max {self.max_m} on every axis")
        return self


class PregraspConfig(StrictModel):
    approach_m: float = Field(default=0.10, ge=0.0, le=0.5)
    lift_m: float = Field(default=0.10, ge=0.0, le=0.5)
    segment_duration_s: float = Field(default=2.0, gt=0.2, le=20)
    gripper_close_width_m: float = Field(default=0.0, ge=0)
    gripper_settle_s: float = Field(default=0.6, ge=0, le=5)


class TaskConfig(StrictModel):
    name: str
    object_size_m: Vec3 = (0.05, 0.05, 0.12)
    object_colour_rgb: Vec3 = (0.1, 0.3, 0.9)
    T_world_obj_start: Pose  # where the fixed grasp expects the object
    T_obj_ee: Pose  # grasp transform: EE (TCP) pose in the object frame
    pregrasp: PregraspConfig = Field(default_factory=PregraspConfig)
    # The head's start pose for this task (joint angles, rad); None: the perception arm's home.
    neck_home_rad: list[float] | None = None
    termination_threshold: float | None = Field(default=None, gt=0, lt=1)  # None: policy default
    termination_debounce_steps: int = Field(default=3, ge=1, le=50)
    max_duration_s: float = Field(default=60.0, gt=0, le=3600)
    max_consecutive_rejections: int = Field(default=3, ge=1, le=100)
    # Execution horizon: a chunk runs at least this long before the next observation is
    # taken (the receding-horizon step). Replanning on every frame with ~0.3 s of latency
    # turns the policy into a delayed feedback loop that oscillates; 0.4 s = 4 policy steps.
    replan_period_s: float = Field(default=0.4, ge=0.0, le=10.0)


class StreamerConfig(StrictModel):
    rate_hz: float = Field(default=500.0, ge=50, le=2000)
    # A setpoint is never applied later than this after it was generated. 50 ms: a loaded 2-core
    # machine delays zenoh deliveries by 20+ ms at times (they then expired and the arm stopped).
    setpoint_deadline_s: float = Field(default=0.05, gt=0, le=0.5)
    # Busy-wait before each tick: time.sleep overshoots ~80 us (p99 110 us) on an idle 2-vCPU
    # VM; a longer spin buys nothing and, at SCHED_FIFO, takes the core from everything else.
    spin_s: float = Field(default=0.00015, ge=0, le=0.005)
    realtime_priority: int = Field(default=50, ge=0, le=99)  # 0 = do not ask for SCHED_FIFO
    runtime_timeout_s: float = Field(default=0.3, gt=0, le=5)
    # The braking guard (the arms must be able to stop short of contact) checks the stop path
    # with this padding, the setpoints with the planner's: plan and track 1 cm clear, always
    # able to stop 5 mm clear. With the planner's 1 cm for both, a UR5 sliding a book into its
    # slot was stopped in 5 of 20 episodes because its braking overshoot reached the 1 cm margin.
    brake_padding_m: float = Field(default=0.005, ge=0, le=0.1)


class PlannerConfig(StrictModel):
    ik_tol_pos_m: float = Field(default=2e-4, gt=0, le=0.01)
    ik_tol_rot_rad: float = Field(default=2e-3, gt=0, le=0.05)
    ik_max_iters: int = Field(default=60, ge=1, le=1000)
    speed_margin: float = Field(default=0.9, gt=0, le=1.0)  # fraction of v_max allowed in a chunk
    # Drop steps due sooner than this: the first kept step must leave the tracker time to
    # blend from the commanded state (a nearer one would be missed and chased).
    step_margin_s: float = Field(default=0.2, ge=0, le=1.0)
    # The first kept step may lie ahead of the commanded state by what the arm should have
    # moved during the latency; the tracker catches up within limits (lagging, never jumping).
    # The speed check of that first step therefore allows this much extra time.
    start_slack_s: float = Field(default=0.1, ge=0, le=2.0)
    collision_padding_m: float = Field(default=0.01, ge=0, le=0.1)


class DriverWatchConfig(StrictModel):
    state_timeout_s: float = Field(default=0.3, gt=0, le=5)  # a driver state older than this stops the episode
    # A driver watchdog trip already stopped that arm and holds it; the episode aborts when
    # trips exceed this count (a transient >100 ms stall on a loaded 2-core machine is survivable,
    # a stream that keeps failing is not).
    max_watchdog_trips: int = Field(default=2, ge=0, le=100)
    connect_timeout_s: float = Field(default=10.0, gt=0, le=120)


class StageLatencyConfig(StrictModel):
    """Simulated compute time per stage (``fixed`` latency model), ms. The defaults stand for a
    GPU workstation running a diffusion policy: SGBM depth + cloud, K-step denoising, IK."""

    perception_ms: float = Field(default=30.0, ge=0, le=2000)
    policy_ms: float = Field(default=120.0, ge=0, le=5000)
    planning_ms: float = Field(default=20.0, ge=0, le=2000)


class SimTimeConfig(StrictModel):
    """Simulated time (dry runs and ``agrt eval``): lockstep step and the latency model."""

    # One window of the clock authority: a message takes one window from sender to receiver, so
    # a driver extrapolates the streamer's newest setpoint across up to a window of its ticks; at
    # 2 ms (one streamer tick, as on hardware) it never does. Larger windows run faster
    # (tools/bench_sim.py: 5 ms 1.6x, 10 ms 1.9x the speed of 2 ms) but the extrapolation shows:
    # at 10 ms a UR5 acceleration 10 % over its limit in every episode, at 5 ms a braking YAM
    # that went on into its own camera mount (book, Rizon 4 rig, 4 of 20 seeds); neither at 2 ms.
    step_ms: float = Field(default=2.0, ge=0.1, le=100)
    # Wall seconds one participant may take for one window before the run halts (naming it):
    # detects a hung process; must outlast the slowest compute step on a loaded machine.
    ack_timeout_s: float = Field(default=60.0, ge=1.0, le=3600)
    latency_model: str = Field(default="fixed", pattern="^(fixed|measured)$")
    latency: StageLatencyConfig = Field(default_factory=StageLatencyConfig)


class RigConfig(StrictModel):
    name: str
    bus: BusConfig = Field(default_factory=BusConfig)
    manipulator: ArmPlacement
    perception: PerceptionArm
    camera: CameraConfig = Field(default_factory=CameraConfig)
    depth: DepthConfig = Field(default_factory=DepthConfig)
    gates: GateConfig = Field(default_factory=GateConfig)
    calibration: CalibrationConfig = Field(default_factory=CalibrationConfig)
    spheres: SphereConfig = Field(default_factory=SphereConfig)
    table: BoxObstacle
    obstacles: list[BoxObstacle] = Field(default_factory=list)
    workspace: WorkspaceConfig = Field(default_factory=WorkspaceConfig)
    task: TaskConfig
    streamer: StreamerConfig = Field(default_factory=StreamerConfig)
    planner: PlannerConfig = Field(default_factory=PlannerConfig)
    drivers: DriverWatchConfig = Field(default_factory=DriverWatchConfig)
    sim: SimTimeConfig = Field(default_factory=SimTimeConfig)

    _source: Path | None = PrivateAttr(default=None)

    @model_validator(mode="after")
    def _brake_inside_plan(self):
        # The stop path is checked with less padding than the plan, never more: a larger brake
        # padding would stop arms on paths the planner accepted (and was silently capped before).
        if self.streamer.brake_padding_m > self.planner.collision_padding_m:
            raise ValueError(f"streamer.brake_padding_m = {self.streamer.brake_padding_m} m must be <= "
                             f"planner.collision_padding_m = {self.planner.collision_padding_m} m")
        return self

    @property
    def arms(self) -> dict[str, ArmPlacement]:
        """Arm role -> placement; roles are the bus names ``manip`` and ``neck``."""
        return {"manip": self.manipulator, "neck": self.perception}

    def T_world_cam_from_flange(self, T_world_pflange: np.ndarray) -> np.ndarray:
        return T_world_pflange @ self.perception.T_pflange_head.T() @ self.perception.T_head_cam.T()


def load_rig(name_or_path: str | Path, manipulator: str | None = None) -> RigConfig:
    """Load a rig by path, by name (``configs/rigs/<name>.yaml``) or, with only a
    manipulator name, the default rig ``configs/rigs/<manipulator>_yam.yaml``."""
    p = Path(name_or_path) if name_or_path else None
    if p is None:
        p = RIGS_DIR / f"{manipulator}_yam.yaml"
    elif p.suffix not in (".yaml", ".yml"):
        p = RIGS_DIR / f"{name_or_path}.yaml"
    if not p.is_file():
        known = sorted(x.stem for x in RIGS_DIR.glob("*.yaml"))
        raise ConfigError(f"rig file not found: {p}; known rigs: {known}")
    rig = load_yaml_model(p, RigConfig)
    if manipulator is not None and rig.manipulator.robot != manipulator:
        raise ConfigError(
            f"{p}: key 'manipulator.robot' is '{rig.manipulator.robot}' but --robot asked for "
            f"'{manipulator}'; pass a rig for that robot with --rig"
        )
    return rig
