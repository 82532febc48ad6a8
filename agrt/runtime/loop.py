"""The asyncio control loop of Algorithm 1 and the episode state machine (DESIGN §2, §6).

The loop only assembles parts handed to it (bus, peers, frame source, cloud builder, policy,
planner). Heavy numeric work runs in worker threads so the event loop keeps its heartbeat.
"""

from __future__ import annotations

import asyncio
import logging

import numpy as np

from agrt import timing

from agrt.bus.messages import JointPlanMsg, RuntimeStatus, StreamerCommand
from agrt.timing import now_ns
from agrt.errors import AgrtError, PerceptionError, PlanningError, PolicyError, SafetyStop
from agrt.geometry import T_to_pose9, inv_T, rotation_angle
from agrt.perception.world_cloud import QualityGateError
from agrt.planning.planner import MANIP, NECK, PlanResult
from agrt.policy.interface import validate_output
from agrt.runtime.episode import ChunkRecord, EpisodeReport, State
from agrt.runtime.latency import LatencyModel, LatencyRecorder
from agrt.runtime.pregrasp import home_q, joint_move, pregrasp_targets

log = logging.getLogger("agrt.runtime")
PREFLIGHT_START_GAP_S = 10.0
ANCHOR_EPS_NS = 5_000_000  # re-anchored step 0 lands this far past the step margin
HEAD_SPEED_WINDOW_NS = 10_000_000  # camera speed over the 10 ms before exposure
# Pre-grasp: the lift waits for the measured gripper to have closed (width this far below
# open, settled to GRIPPER_SETTLED_M over the window); the hold before it is usually enough.
GRIPPER_CLOSED_BY_M = 0.005
GRIPPER_SETTLED_M = 0.0005
GRIPPER_SETTLE_WINDOW_S = 0.1
GRIPPER_CLOSE_TIMEOUT_S = 3.0
# A streamer status this long after a resume + plan reflects them (it handles bus messages every
# 2 ms tick and publishes status every 40 ms); an older one may still carry the previous stop.
STATUS_SETTLE_NS = 100_000_000


class Runtime:
    def __init__(self, rig, policy, planner, builder, bus, peers, report: EpisodeReport,
                 termination_threshold: float, frames, say=print, calibrator=None, robot_filter=None,
                 latency_model: LatencyModel | None = None):
        self.rig, self.policy, self.planner, self.builder = rig, policy, planner, builder
        self.frames = frames  # a FrameInput: colour + depth at an exposure time
        self.calibrator = calibrator  # first-frame world calibration + drift re-check, or None
        self.robot_filter = robot_filter  # RobotPointFilter or None
        self._grasped = False
        self.bus, self.peers, self.report, self.say = bus, peers, report, say
        self.meta = policy.metadata
        self.threshold = termination_threshold
        self.lat = LatencyRecorder({"policy": 1e3 * self.meta.dt_s})
        self.latency_model = latency_model or LatencyModel("wall")
        self.state = State.CONNECT
        self._plan_id = 0
        self._status_seq = 0
        self._last_frame_seq = -1
        self._pub_plan = bus.publisher(bus.keys.streamer_plan, block=True)
        self._pub_cmd = bus.publisher(bus.keys.streamer_command, block=True)
        self._pub_status = bus.publisher(bus.keys.runtime_status)
        self._token = bus.alive_token(bus.keys.runtime_alive)
        self._n_frames = 0

    # -- small helpers ----------------------------------------------------------------------
    def _enter(self, st: State) -> None:
        self.state = st
        self.report.states.append((st.value, now_ns()))
        self.say(f"[agrt] state -> {st.value}")

    def _check_peers(self) -> None:
        reason = self.peers.check()
        if reason:
            raise SafetyStop(reason)

    def command_streamer(self, command: str, reason: str) -> None:
        t_ns = now_ns()
        if command == "stop":
            self.report.stops.append((t_ns, reason))
        self._pub_cmd.put(StreamerCommand(command, reason, t_ns).encode())

    async def _sleep_until(self, t_ns: int) -> None:
        while now_ns() < t_ns:
            self._check_peers()
            await timing.asleep(min(0.02, max(0.0, (t_ns - now_ns()) / 1e9)))

    async def _heartbeat(self) -> None:
        while True:
            self._status_seq += 1
            msg = RuntimeStatus(now_ns(), self._status_seq, self.state.value, self.report.reason,
                                self.lat.medians())
            self._pub_status.put(msg.encode())
            await timing.asleep(0.05)

    async def _compute(self, fn, *args):
        """``fn(*args)`` in a worker thread: (result, wall ms, process CPU ms)."""
        t0, c0 = timing.perf_s(), timing.cpu_s()
        res = await asyncio.to_thread(fn, *args)
        return res, (timing.perf_s() - t0) * 1e3, (timing.cpu_s() - c0) * 1e3

    async def _charge(self, stage: str, wall_ms: float, cpu_ms: float) -> None:
        """Record the stage's latency by the latency model, and let it pass on a simulated clock
        (on the wall clock it already has)."""
        ms = self.latency_model.charge_ms(stage, wall_ms, cpu_ms)
        if self.latency_model.kind != "wall":
            await timing.asleep(ms / 1e3)
        self.lat.add(stage, ms)

    def _start(self) -> dict[str, tuple[int, np.ndarray]]:
        return {r: self.peers.commanded(r) for r in (MANIP, NECK)}

    def _send(self, res: PlanResult, kind: str, t_obs_ns: int) -> None:
        self._plan_id += 1
        arms = [MANIP, NECK]
        n = max(res.q_rad[a].shape[1] for a in arms)
        q = np.full((2, len(res.t_ns), n), np.nan)
        grip = np.full((2, len(res.t_ns)), np.nan)
        for i, a in enumerate(arms):
            q[i, :, : res.q_rad[a].shape[1]] = res.q_rad[a]
            grip[i] = res.gripper_m.get(a, grip[i])
        msg = JointPlanMsg(self._plan_id, t_obs_ns, arms, res.t_ns.astype(np.int64), q,
                           np.array([res.q_rad[a].shape[1] for a in arms], dtype=np.int64), grip)
        self._pub_plan.put(msg.encode())
        clipped = next((f.step for f in res.failures if f.arm == NECK), None)
        tg = res.targets
        self.report.chunks.append(ChunkRecord(
            self._plan_id, kind, now_ns(), t_obs_ns, res.outcome, res.t_ns.tolist(),
            T_to_pose9(tg["Ts_world_ee"]).tolist() if "Ts_world_ee" in tg else [],
            T_to_pose9(tg["Ts_world_obj"]).tolist() if "Ts_world_obj" in tg else [],
            T_to_pose9(tg["Ts_world_pflange"]).tolist() if "Ts_world_pflange" in tg else [],
            clipped, {a: res.q_rad[a].tolist() for a in arms},
            T_to_pose9(tg["T_world_obj_step0"]).tolist() if "T_world_obj_step0" in tg else []))

    async def _execute(self, res: PlanResult, kind: str) -> None:
        """Send a scripted plan (home / pre-grasp) and wait until it has been tracked."""
        if not res.ok:
            raise PlanningError(f"{kind} motion rejected: {res.reason}")
        self.command_streamer("resume", kind)
        t_sent_ns = now_ns()
        self._send(res, kind, t_sent_ns)
        await self._await_tracked(self._plan_id, t_sent_ns, int(res.t_ns[-1]) + int(0.3e9), kind)

    async def _await_tracked(self, plan_id: int, t_sent_ns: int, t_end_ns: int, kind: str) -> None:
        """Until ``t_end_ns``; SafetyStop as soon as the streamer reports a stop after the
        plan was sent (a driver that stopped by itself, a predicted collision), or at the end
        if it never took the plan. The next step assumes the arms got where this plan goes: a
        loaded UR driver that stopped mid-way through the pre-grasp left the gripper open."""
        while now_ns() < t_end_ns:
            self._check_peers()
            st = self.peers.streamer
            if st is not None and st.t_ns > t_sent_ns + STATUS_SETTLE_NS and st.stop_reason:
                raise SafetyStop(f"{kind} motion (plan {plan_id}) interrupted: {st.stop_reason}")
            await timing.asleep(min(0.02, max(0.0, (t_end_ns - now_ns()) / 1e9)))
        st = self.peers.streamer
        if st is None or st.plan_id != plan_id:
            raise SafetyStop(f"{kind} motion (plan {plan_id}) was not taken by the streamer (it reports plan "
                             f"{None if st is None else st.plan_id}, mode {None if st is None else st.mode})")

    # -- perception / policy / planning stages -------------------------------------------
    async def observe(self, exposed_after_ns: int = 0):
        """Newest fresh frame -> world cloud at the camera pose of its exposure time.

        ``exposed_after_ns``: only frames exposed after this time count. The loop passes the
        send time of its last chunk: a frame from before it shows the arms still following
        the previous plan, and a chunk built on it contradicts the one being executed (in a
        loaded dry run that made consecutive chunks disagree by +-3 cm)."""
        max_age_ns = int(self.rig.camera.max_frame_age_s * 1e9)
        while True:
            self._check_peers()
            oldest_ns = max(exposed_after_ns, now_ns() - max_age_ns)  # no depth work on old frames
            c0 = timing.cpu_s()
            frame = await asyncio.to_thread(self.frames.read, self.rig.camera.max_frame_age_s, oldest_ns)
            frame_cpu_ms = (timing.cpu_s() - c0) * 1e3
            age = now_ns() - frame.t_exposure_ns
            if frame.seq > self._last_frame_seq and age <= max_age_ns and frame.t_exposure_ns > exposed_after_ns:
                break
            self.report.skipped["stale_frame" if age > max_age_ns else "frame_before_last_chunk"] += 1
        self._last_frame_seq = frame.seq
        self._n_frames += 1
        self.lat.add("frame_age", age / 1e6)
        for k in ("depth_ms",):
            if k in frame.stats:
                self.lat.add("depth", frame.stats[k])
        t_exp = frame.t_exposure_ns - int(self.rig.camera.latency_s * 1e9)
        q_neck = self.peers.history[NECK].at(t_exp)
        self._gate_head_speed(t_exp)
        if self.calibrator is not None and frame.stereo is not None:
            await asyncio.to_thread(self.calibrator.recheck, frame, q_neck, self._n_frames)
        obs, cloud_ms, cloud_cpu_ms = await self._compute(self.builder.build, t_exp, frame.rgb, frame.depth_m,
                                                          frame.K, q_neck, self._point_filter(t_exp, q_neck))
        self.lat.add("cloud", cloud_ms)
        await self._charge("perception", frame.stats.get("depth_ms", 0.0) + cloud_ms, frame_cpu_ms + cloud_cpu_ms)
        return obs

    def _point_filter(self, t_exp: int, q_neck: np.ndarray):
        """Removal of points on the arms as they were at the exposure; the grasped object stays."""
        if self.robot_filter is None:
            return None
        q = {MANIP: self.peers.history[MANIP].at(t_exp), NECK: q_neck}
        keep_boxes = []
        if self._grasped:
            task = self.rig.task
            T_world_obj = self.planner.kin[MANIP].fk_ee(q[MANIP]) @ inv_T(task.T_obj_ee.T())
            keep_boxes.append((T_world_obj, tuple(task.object_size_m)))
        return lambda pts: self.robot_filter.keep_mask(pts, q, keep_boxes)

    def _gate_head_speed(self, t_exp: int) -> None:
        """Skip frames exposed while the camera moved fast (motion blur, pose uncertainty):
        camera speed from the neck's FK 10 ms before and at the exposure."""
        h = self.peers.history[NECK]
        try:
            qa, qb = h.at(t_exp - HEAD_SPEED_WINDOW_NS), h.at(t_exp)
        except PerceptionError:
            return  # history too short around the exposure: the pose lookup itself decides
        Ta = self.builder.fk_neck(qa) @ self.builder.T_pflange_cam
        Tb = self.builder.fk_neck(qb) @ self.builder.T_pflange_cam
        dt_s = HEAD_SPEED_WINDOW_NS / 1e9
        v = float(np.linalg.norm(Tb[:3, 3] - Ta[:3, 3])) / dt_s
        w = rotation_angle(Ta[:3, :3].T @ Tb[:3, :3]) / dt_s
        g = self.rig.gates
        if v > g.max_head_speed_m_s or w > g.max_head_rate_rad_s:
            raise QualityGateError(f"camera moved at {v:.2f} m/s, {w:.2f} rad/s during exposure (gates "
                                   f"{g.max_head_speed_m_s} m/s, {g.max_head_rate_rad_s} rad/s)")

    async def infer(self, obs):
        out, wall_ms, cpu_ms = await self._compute(self.policy.predict, obs.points)
        await self._charge("policy", wall_ms, cpu_ms)
        self.report.inferences += 1
        validate_output(out, self.meta, np.asarray(self.rig.workspace.min_m), np.asarray(self.rig.workspace.max_m))
        return out

    async def plan(self, out, obs, start, now: int | None = None, t_anchor_ns: int | None = None) -> PlanResult:
        """Plan a chunk whose step 0 is due at ``t_anchor_ns`` (default: the observation time)."""
        res, wall_ms, cpu_ms = await self._compute(
            self.planner.plan_chunk, out.Ts_world_obj(), out.Ts_head0_head(),
            obs.t_obs_ns if t_anchor_ns is None else t_anchor_ns, self.meta.dt_s,
            now_ns() if now is None else now, obs.T_world_head, start)
        await self._charge("planning", wall_ms, cpu_ms)
        return res

    # -- episode ------------------------------------------------------------------------
    async def run(self) -> EpisodeReport:
        hb = asyncio.create_task(self._heartbeat())
        t_start = timing.monotonic_s()
        try:
            await self._connect_and_arm()
            await self._calibrate_world()
            await self._go_home()
            lift_plan = await self._preflight()
            await self._pregrasp(lift_plan)
            await self._motion(t_start)
            self._enter(State.HOLD)
            self.command_streamer("stop", "episode terminated")
            await timing.asleep(0.5)
            self._enter(State.DONE)
        finally:
            hb.cancel()
            self.report.latency = self.lat.summary()
            self.report.latency_model = self.latency_model.describe()
            if self.peers.streamer is not None:
                s = self.peers.streamer
                self.report.streamer = {"clock": s.clock, "lateness_us": s.lateness_us, "ticks": s.ticks,
                                        "overruns": s.overruns}
        return self.report

    async def _connect_and_arm(self) -> None:
        from agrt.runtime.peers import driver_control, driver_info

        self._enter(State.CONNECT)
        await self.peers.wait_ready_async(self.rig.drivers.connect_timeout_s)
        for role in (MANIP, NECK):
            info = await asyncio.to_thread(driver_info, self.bus, role)
            want = self.planner.kin[role].config.joint_names
            if info.joint_names != want:
                raise AgrtError(f"driver '{role}' reports joints {info.joint_names}, config expects {want}")
        try:  # the camera is a peer like the drivers: wait for it while connecting
            await asyncio.to_thread(self.frames.read, self.rig.drivers.connect_timeout_s)
        except PerceptionError as e:
            raise PerceptionError(f"camera '{self.rig.camera.name}' not ready within "
                                  f"{self.rig.drivers.connect_timeout_s:.0f} s of connecting: {e}") from None
        self._enter(State.ARM)
        for role in (MANIP, NECK):
            await asyncio.to_thread(driver_control, self.bus, role, "enable", "episode start")
        await timing.asleep(2 * self.rig.drivers.state_timeout_s)  # states from the enabled drivers
        self.peers.mark_armed()
        self._check_peers()

    async def _calibrate_world(self) -> None:
        """World calibration (DESIGN §1): the neck goes to the rig's calibration pose, the first
        frame taken there at rest solves T_world_pbase. Any error stops before the policy runs."""
        if self.calibrator is None:
            return
        self._enter(State.CALIBRATE)
        q_calib = self.rig.perception.q_calib_rad
        if q_calib is not None:
            start = self._start()
            res = joint_move(self.planner, start, {MANIP: start[MANIP][1], NECK: np.asarray(q_calib, float)},
                             "the calibration pose")
            if res is not None:
                await self._execute(res, "calibration_pose")
        frame = await self._frame_after(now_ns())
        if frame.stereo is None:
            raise PerceptionError("calibration needs a stereo frame; this camera input gives none "
                                  "(set calibration.enabled: false with camera.kind sim_rgbd)")
        t_exp = frame.t_exposure_ns - int(self.rig.camera.latency_s * 1e9)
        res = await asyncio.to_thread(self.calibrator.calibrate, frame, self.peers.history[NECK].at(t_exp))
        self.report.calibration = res
        self.say(f"[agrt] calibrated T_world_pbase: {res['summary']}")

    async def _frame_after(self, t_ns: int):
        """The first frame exposed after ``t_ns`` (e.g. once the neck is at rest)."""
        deadline = timing.monotonic_s() + self.rig.drivers.connect_timeout_s
        while timing.monotonic_s() < deadline:
            self._check_peers()
            frame = await asyncio.to_thread(self.frames.read, self.rig.camera.max_frame_age_s)
            if frame.t_exposure_ns > t_ns:
                return frame
        raise PerceptionError(f"no frame exposed after the calibration pose was reached within "
                              f"{self.rig.drivers.connect_timeout_s:.0f} s")

    async def _go_home(self) -> None:
        self._enter(State.HOME)
        res = joint_move(self.planner, self._start(), home_q(self.rig, self.planner), "home")
        if res is not None:
            await self._execute(res, "home")

    async def _preflight(self) -> PlanResult:
        """Go/no-go before anything moves: the first real observation through the policy and
        the planner (from the configuration the pre-grasp will end in)."""
        self._enter(State.PREFLIGHT)
        start = self._start()
        segments = pregrasp_targets(self.rig, self.planner, start)
        obs = await self.observe()
        out = await self.infer(obs)
        t_end, q_lift = segments.end_state
        # The object is still on the table in this observation, so the chunk does not start
        # where the lift ends: check every step (IK, limits, step-to-step speed, collisions of
        # both arms) but not the speed from the lift pose to the first step, and without the
        # object in hand (it would touch the table it stands on).
        t_from = obs.t_obs_ns - int(PREFLIGHT_START_GAP_S * 1e9)
        res = await self.plan(out, obs, {MANIP: (t_from, q_lift), NECK: (t_from, start[NECK][1])},
                              now=obs.t_obs_ns)
        if not res.ok:
            raise PlanningError(f"preflight: the policy's first chunk is infeasible: {res.reason}")
        self.say(f"[agrt] preflight ok: first chunk {res.outcome}, policy {self.lat.medians().get('policy', 0):.1f} ms")
        return segments

    async def _pregrasp(self, segments) -> None:
        if segments.home is not None:  # only when something moved the arms since _go_home
            await self._execute(segments.home, "home")
        self._enter(State.PRE_GRASP)
        await self._execute(segments.close_part(), "pre_grasp")
        lift = segments.lift_part()
        if lift is not None:
            # Lift only once the measured gripper has closed: a gripper that reports late (a
            # loaded driver, a slow Robotiq) would otherwise leave the object on the table.
            await self._await_gripper_closed()
            await self._execute(lift, "pre_grasp")
        self.planner.attach_grasped(self.rig.task)
        self._grasped = True

    async def _await_gripper_closed(self, timeout_s: float = GRIPPER_CLOSE_TIMEOUT_S) -> None:
        """Until the manipulator's measured gripper width is below open by GRIPPER_CLOSED_BY_M
        and has settled (moved < GRIPPER_SETTLED_M over GRIPPER_SETTLE_WINDOW_S); SafetyStop
        after ``timeout_s`` (the arm holds at the grasp pose)."""
        gripper = self.planner.kin[MANIP].config.gripper
        if gripper.kind == "none":
            return
        deadline = timing.monotonic_s() + timeout_s
        last = None  # (monotonic s, width m) of the last sample that moved
        while True:
            self._check_peers()
            w = self.peers.states[MANIP].gripper_m
            now = timing.monotonic_s()
            if w is not None and w <= gripper.open_width_m - GRIPPER_CLOSED_BY_M:
                if last is not None and abs(w - last[1]) < GRIPPER_SETTLED_M:
                    if now - last[0] >= GRIPPER_SETTLE_WINDOW_S:
                        return
                else:
                    last = (now, w)
            if now > deadline:
                raise SafetyStop(f"pre-grasp: the gripper did not close within {timeout_s:.1f} s (measured "
                                 f"width {w if w is None else round(w, 4)} m, open {gripper.open_width_m} m); "
                                 "not lifting")
            await timing.asleep(0.02)

    async def _motion(self, t_start: float) -> None:
        self._enter(State.MOTION)
        task = self.rig.task
        above, rejections = 0, 0
        # The first frame must show the arms at rest after the pre-grasp, not the end of the lift.
        next_obs_ns, last_sent_ns = 0, now_ns()
        while True:
            await self._sleep_until(next_obs_ns)  # let the current chunk run (receding horizon)
            self._check_peers()
            if timing.monotonic_s() - t_start > task.max_duration_s:
                raise SafetyStop(f"episode exceeded max_duration_s = {task.max_duration_s} s without terminating")
            t_loop_s = timing.monotonic_s()
            try:
                obs = await self.observe(exposed_after_ns=last_sent_ns)
                out = await self.infer(obs)
            except (PerceptionError, PolicyError) as e:
                self.report.skipped[type(e).__name__] += 1
                rejections += 1
                self.report.rejections.append(str(e))
                self.say(f"[agrt] step skipped, holding: {e}")
                self.command_streamer("stop", str(e))
                if rejections >= task.max_consecutive_rejections:
                    raise SafetyStop(f"{rejections} consecutive steps failed; last: {e}") from None
                continue
            self.report.termination_p.append(float(out.terminate))
            above = above + 1 if out.terminate > self.threshold else 0
            if above >= task.termination_debounce_steps:
                self._enter(State.TERMINATE)
                self.say(f"[agrt] termination flag above {self.threshold} for {above} steps")
                return
            anchor = None
            if self.peers.at_rest_since(obs.t_obs_ns):
                # Nothing moved since the frame was exposed, so it still shows the present:
                # start the chunk now from its step 0 (where everything is) instead of asking
                # the resting arms to catch up with steps timed from the exposure.
                now = now_ns()
                anchor = now + int(self.planner.cfg.step_margin_s * 1e9) + ANCHOR_EPS_NS
            res = await self.plan(out, obs, self._start(), t_anchor_ns=anchor)
            if res.ok:
                rejections = 0
                self.command_streamer("resume", "new chunk")
                self._send(res, "policy", obs.t_obs_ns)
                last_sent_ns = now_ns()
                next_obs_ns = last_sent_ns + int(task.replan_period_s * 1e9)
                self.report.chunks_executed += res.outcome == "execute"
                self.report.chunks_clipped += res.outcome == "clip"
                if res.outcome == "clip":
                    self.say(f"[agrt] head clipped: {res.reason}")
            else:
                rejections += 1
                self.report.chunks_rejected += 1
                self.report.rejections.append(res.reason)
                self.command_streamer("stop", res.reason)
                self.say(f"[agrt] chunk rejected, holding: {res.reason}")
                if rejections >= task.max_consecutive_rejections:
                    raise PlanningError(f"{rejections} consecutive chunks rejected; last: {res.reason}")
            self.lat.add("obs_to_plan", (now_ns() - obs.t_obs_ns) / 1e6)
            self.lat.add("loop", (timing.monotonic_s() - t_loop_s) * 1e3)
