"""The public classes of the fake ``flexivrdk``, built for one SDK version (1.9 / 2.0 / 2.1).

Names, argument order, enum values and return shapes follow the introspected signatures in
``shared/facts/flexivrdk-signatures/`` (facts/drivers.md §1.1, §6). Only the subset a joint-
position driver uses is implemented; everything else is absent, not silently accepted.
"""

from __future__ import annotations

import enum
import re
from types import SimpleNamespace

from agrt import timing

from ._sim import DOF, TAU_MAX, World

MODES = {"UNKNOWN": 0, "IDLE": 1, "NRT_JOINT_IMPEDANCE": 4, "NRT_JOINT_POSITION": 6, "NRT_PLAN_EXECUTION": 7,
         "NRT_PRIMITIVE_EXECUTION": 8, "NRT_CARTESIAN_MOTION_FORCE": 10, "NRT_SUPER_PRIMITIVE": 11}
RT_MODES_21 = {"RT_JOINT_TORQUE": 2, "RT_JOINT_IMPEDANCE": 3, "RT_JOINT_POSITION": 5, "RT_CARTESIAN_MOTION_FORCE": 9}
STATUS = ["UNKNOWN", "READY", "BOOTING", "ESTOP_NOT_RELEASED", "NOT_ENABLED", "RELEASING_BRAKE", "MINOR_FAULT",
          "CRITICAL_FAULT", "IN_REDUCED_STATE", "IN_RECOVERY_STATE", "IN_MANUAL_MODE", "IN_AUTO_MODE"]
GROUPS_20 = {"UNKNOWN": 0, "ARMS": 2, "ARM_1": 3, "ARM_2": 4, "FIRST": 2, "LAST": 4}
GROUPS_21 = {"UNKNOWN": -1, "ALL": 0, "ARMS": 2, "ARM_1": 3, "ARM_2": 4, "EXT_AXIS": 5, "FIRST": 0, "LAST": 5}
PRODUCTS_21 = {"UNKNOWN": 0, "Enlight_L": 1, "Enlight_LL": 2, "MICO_Core": 3, "MICO_Plus": 4, "MICO_Ultra": 5}
SN_12 = re.compile(r"^[A-Za-z][A-Za-z0-9]*-\d{6}$")  # fake's reading of the <=2.0 format: Rizon4-123456
SN_21 = re.compile(r"^(?P<model>[A-Za-z][A-Za-z0-9]*(?:[- ][A-Za-z0-9]+)*)-\d{6}$")


class RobotStates(SimpleNamespace):
    """Default-constructed like the real one: empty joint lists, zero-filled poses."""

    def __init__(self):
        super().__init__(q=[], theta=[], dq=[], dtheta=[], tau=[], tau_dot=[], tau_ext=[], tau_interact=[],
                         temperature=[], tcp_pose=[0.0] * 7, flange_pose=[0.0] * 7, tcp_twist=[0.0] * 6,
                         tcp_wrench=[0.0] * 6, timestamp=(0, 0))


class RobotInfo(SimpleNamespace):
    pass


class GripperStates(SimpleNamespace):
    def __init__(self):
        super().__init__(width=0.0, force=0.0, is_moving=False)


class GripperParams(SimpleNamespace):
    pass


class NrtJointPositionCmd:
    """2.x: target positions/velocities and the planner's velocity/acceleration bounds."""

    def __init__(self, q_d=(), dq_d=(), dq_max=(), ddq_max=()):
        self.q_d, self.dq_d, self.dq_max, self.ddq_max = list(q_d), list(dq_d), list(dq_max), list(ddq_max)


def build(version: str, world: World) -> dict:
    """Module namespace of the fake for ``version`` ("1.9.4.1", "2.0.0" or "2.1.0")."""
    major_minor = tuple(int(x) for x in version.split(".")[:2])
    v21, v2x = major_minor >= (2, 1), major_minor >= (2, 0)
    status = {n: i for i, n in enumerate(STATUS)}
    if v21:
        status["NOT_SERVO_ON"] = status.pop("NOT_ENABLED")
    ns: dict = {
        "Mode": enum.IntEnum("Mode", {**MODES, **(RT_MODES_21 if v21 else {})}),
        "OperationalStatus": enum.IntEnum("OperationalStatus", status),
        "RobotStates": RobotStates, "RobotInfo": RobotInfo, "GripperStates": GripperStates,
        "GripperParams": GripperParams, "kSerialJointDoF": DOF, "kPoseSize": 7, "kCartDoF": 6, "kMaxExtAxes": 6,
    }
    if v2x:
        ns["JointGroup"] = enum.IntEnum("JointGroup", GROUPS_21 if v21 else GROUPS_20)
        ns["NrtJointPositionCmd"] = NrtJointPositionCmd
    if v21:
        ns["ProductModel"] = enum.IntEnum("ProductModel", PRODUCTS_21)
    ns["Robot"] = _robot_class(ns, world, version, v2x, v21)
    ns["Gripper"] = _gripper_class(ns, v21)
    return ns


def _check_serial(sn: str, v21: bool) -> None:
    if not v21:
        if not SN_12.match(sn):
            raise ValueError(f"[flexiv::rdk::Robot] Format of the robot serial number [{sn}] is invalid, "
                             "correct format is e.g. Rizon4-123456")
        return
    m = SN_21.match(sn)
    if not m:
        raise ValueError(f"[flexiv::rdk::Robot] Format of the robot serial number [{sn}] is invalid, "
                         "correct format is e.g. Enlight-L-123456 or Enlight L-123456")
    model = m.group("model").replace("-", "_").replace(" ", "_")
    if model not in PRODUCTS_21 or model == "UNKNOWN":
        raise RuntimeError(f"[flexiv::rdk::Robot] Product model [{m.group('model')}] is not supported")


def _robot_class(ns: dict, world: World, version: str, v2x: bool, v21: bool) -> type:
    Mode, Status = ns["Mode"], ns["OperationalStatus"]
    group = ns["JointGroup"].ARM_1 if v21 else (ns["JointGroup"].ARMS if v2x else None)

    def per_group(x):
        return {group: x} if v2x else x

    def _init(self, robot_sn: str, network_interface_whitelist=(), verbose: bool = True, lite: bool = False):
        _check_serial(robot_sn, v21)
        sim = world.robots.get(robot_sn)
        if sim is None:
            timing.wall_sleep_s(world.connect_timeout_s)
            raise RuntimeError(f"[flexiv::rdk::Robot] Failed to connect to robot [{robot_sn}]: no robot with "
                               "this serial number answered within the timeout")
        self._sim, self._lite = sim, lite
        sim.clients += 1

    def init_21(self, robot_sn: str, verbose: bool = True, lite: bool = False):
        _init(self, robot_sn, verbose=verbose, lite=lite)

    def states(self):
        q, dq, tau = self._sim.measure()
        st = RobotStates()
        t = timing.wall_ns()
        st.q, st.theta, st.dq, st.dtheta, st.tau = q.tolist(), q.tolist(), dq.tolist(), dq.tolist(), tau.tolist()
        st.tau_ext, st.tau_dot = [0.0] * DOF, [0.0] * DOF
        st.timestamp = (t // 1_000_000_000, t % 1_000_000_000)
        return per_group(st)

    def info(self):
        s = self._sim
        lim = {"q_min": s.q_min.tolist(), "q_max": s.q_max.tolist(), "dq_max": s.dq_max.tolist(), "tau_max": TAU_MAX.tolist()}
        common = {"serial_num": s.serial, "software_ver": s.software_ver, "license_type": "fake"}
        if v21:
            return RobotInfo(**common, product_model=s.model, DoF={group: DOF},
                             **{k: {group: v} for k, v in lim.items()})
        return RobotInfo(**common, model_name=s.model, DoF=DOF, DoF_m=DOF, DoF_e=0, has_FT_sensor=False, **lim)

    def switch_mode(self, mode):
        self._sim.switch_mode(int(mode), Mode(mode).name)

    def send_12(self, positions, velocities, max_vel, max_acc):
        self._sim.send_joint_position(positions, velocities, max_vel, max_acc)

    def send_2x(self, cmds):
        if set(cmds) != {group}:
            raise ValueError(f"[flexiv::rdk::Robot] SendJointPosition: commands must be for {[group]}")
        c = cmds[group]
        self._sim.send_joint_position(c.q_d, c.dq_d, c.dq_max, c.ddq_max)

    def stopped(self):
        return per_group(not any(self._sim.measure()[1]))

    attrs = {
        "__init__": init_21 if v21 else _init,
        "connected": lambda self: self._sim.connected,
        "fault": lambda self: self._sim.fault is not None,
        "estop_released": lambda self: not self._sim.estop,
        "operational": lambda self: self._sim.operational(),
        "operational_status": lambda self: Status(self._sim.status_value()),
        "reduced": lambda self: False, "recovery": lambda self: False,
        "busy": lambda self: False, "lite": lambda self: self._lite,
        "mode": lambda self: Mode(self._sim.mode),
        "ClearFault": lambda self, timeout_sec=30: self._sim.clear_fault(timeout_sec),
        "SwitchMode": switch_mode, "Stop": lambda self: self._sim.stop(),
        "SendJointPosition": send_2x if v2x else send_12,
        "states": states, "info": info, "stopped": stopped, "event_log": lambda self: [],
    }
    if v2x:
        attrs["all_stopped"] = lambda self: not any(self._sim.measure()[1])
    if v21:
        attrs["ServoOn"] = lambda self: self._sim.enable()
        attrs["enabling_device_on"] = lambda self: False
    else:
        attrs["Enable"] = lambda self: self._sim.enable()
        attrs["enabling_button_pressed"] = lambda self: False
        attrs["RunAutoRecovery"] = lambda self: None
    if v2x and not v21:
        attrs["groups"] = lambda self: [group]
    return type("Robot", (), {**attrs, "__module__": "flexivrdk", "__doc__": f"fake flexivrdk {version} Robot"})


def _gripper_class(ns: dict, v21: bool) -> type:
    """1.9/2.0: no group argument; 2.1: ``group`` first and per-group ``states``/``params``."""

    class _Gripper:
        __module__ = "flexivrdk"

        def __init__(self, robot):
            self._sim = robot._sim

        def _g(self, op: str):
            g = self._sim.gripper
            if g.enabled is None:
                raise RuntimeError(f"[flexiv::rdk::Gripper] {op}: no gripper enabled; call Enable(name) first")
            return g

        def _enable(self, name: str) -> None:
            g = self._sim.gripper
            self._sim.log_call("Gripper.Enable", name)
            if name not in g.names:
                raise RuntimeError(f"[flexiv::rdk::Gripper] Enable: no gripper named [{name}] in the robot's "
                                   f"device list {list(g.names)}")
            g.enabled = name

        def _move(self, width: float, velocity: float, force_limit: float) -> None:
            with self._sim.lock:
                g = self._g("Move")
                self._sim.log_call("Gripper.Move", width, velocity, force_limit)
                if not g.min_width_m <= width <= g.max_width_m or not g.min_vel_m_s <= velocity <= g.max_vel_m_s:
                    raise ValueError(f"[flexiv::rdk::Gripper] Move: width {width} m or velocity {velocity} m/s "
                                     "outside the gripper's range")
                g.advance(timing.wall_monotonic_s())
                g.target_m, g.vel_m_s = float(width), float(velocity)

        def _stop(self) -> None:
            with self._sim.lock:
                g = self._g("Stop")
                self._sim.log_call("Gripper.Stop")
                g.advance(timing.wall_monotonic_s())
                g.target_m = None

        def _states(self):
            with self._sim.lock:
                g = self._sim.gripper
                g.advance(timing.wall_monotonic_s())
                st = GripperStates()
                st.width, st.is_moving = g.width_m, g.moving
                return st

        def _params(self):
            g = self._sim.gripper
            return GripperParams(name=g.enabled or "", min_width=g.min_width_m, max_width=g.max_width_m,
                                 min_vel=g.min_vel_m_s, max_vel=g.max_vel_m_s, min_force=g.min_force_n,
                                 max_force=g.max_force_n)

    if v21:
        grp = ns["JointGroup"].ARM_1
        methods = {"Enable": lambda self, group, name: self._enable(name),
                   "Move": lambda self, group, width, velocity, force_limit: self._move(width, velocity, force_limit),
                   "Stop": lambda self, group: self._stop(),
                   "states": lambda self: {grp: self._states()}, "params": lambda self: {grp: self._params()}}
    else:
        methods = {"Enable": lambda self, name: self._enable(name),
                   "Move": lambda self, width, velocity, force_limit: self._move(width, velocity, force_limit),
                   "Stop": lambda self: self._stop(), "states": lambda self: self._states(),
                   "params": lambda self: self._params()}
    return type("Gripper", (_Gripper,), methods)
