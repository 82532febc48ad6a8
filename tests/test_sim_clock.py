"""Lockstep simulated time over real zenoh sessions (loopback): the authority, participants,
the message barrier, asyncio on simulated time, and the errors that end a run."""

from __future__ import annotations

import asyncio
import threading
import time

import pytest
import zenoh

from agrt.bus.session import session_config
from agrt.errors import ClockEnded, ClockError
from agrt.timing.authority import Authority
from agrt.timing.protocol import SIM_EPOCH_NS
from agrt.timing.sim import SimClock

STEP_NS = 2_000_000
ROLES = ("runtime", "streamer", "manip", "neck", "camera")


class Rig:
    """An authority thread plus participant clocks, each on its own zenoh session."""

    def __init__(self, bus_cfg, names, **auth_kw):
        self.cfg, self.sessions, self.errors = bus_cfg, [], []
        self.auth = Authority(self._session("clock"), bus_cfg.rig_id, list(names), STEP_NS, **auth_kw)
        self.result: dict = {}
        self.thread = threading.Thread(target=self._run, daemon=True)
        self.clocks = {}
        for name, role in zip(names, ROLES):
            c = SimClock(name, barrier_timeout_s=5.0, start_timeout_s=20.0)
            c.attach(self._session(role), bus_cfg.rig_id)
            self.clocks[name] = c
        self.thread.start()

    def _session(self, role):
        s = zenoh.open(session_config(self.cfg, role))
        self.sessions.append(s)
        return s

    def _run(self):
        try:
            self.result.update(self.auth.run())
        except ClockError as e:
            self.errors.append(str(e))

    def session_of(self, name):
        return self.sessions[1 + list(self.clocks).index(name)]

    def close(self):
        self.thread.join(10)
        self.auth.close()
        for s in self.sessions:
            s.close()


@pytest.fixture
def make_rig(bus_cfg):
    made = []

    def make(names, **kw):
        made.append(Rig(bus_cfg, names, **kw))
        return made[-1]

    yield make
    for r in made:
        r.close()


def _steps(clock, n, body=lambda i: None):
    for i in range(n):
        clock.sleep_until_monotonic_ns(SIM_EPOCH_NS + i * STEP_NS)
        body(i)


def test_messages_arrive_at_the_next_window_in_a_fixed_order(make_rig):
    rig = make_rig(["a", "b", "c"], end_when_left=["a", "b"])
    a, b, c = (rig.clocks[n] for n in "abc")
    pa = a.publisher(rig.session_of("a"), "agrt/x/data")
    pb = b.publisher(rig.session_of("b"), "agrt/x/data")
    got = []
    c.subscribe(rig.session_of("c"), "agrt/x/data",
                lambda s: got.append((c._step, s.payload.to_bytes().decode())))

    def run(clock, pub, tag):
        _steps(clock, 200, lambda i: (pub.put(f"{tag}{i}-1".encode()), pub.put(f"{tag}{i}-2".encode())))
        clock.leave()

    threads = [threading.Thread(target=run, args=(a, pa, "a")), threading.Thread(target=run, args=(b, pb, "b"))]
    for t in threads:
        t.start()
    with pytest.raises(ClockEnded):
        _steps(c, 10_000)
    for t in threads:
        t.join()
    assert not rig.errors
    # Published in window i, delivered at the start of window i + 1: sender a before b, each in order.
    want = [(i + 1, f"{tag}{i}-{k}") for i in range(199) for tag in "ab" for k in (1, 2)]
    assert got[: len(want)] == want


def test_time_waits_for_the_slowest_participant(make_rig):
    rig = make_rig(["fast", "slow"], end_when_left=["fast"])
    fast, slow = rig.clocks["fast"], rig.clocks["slow"]
    seen = []

    def run_fast():
        _steps(fast, 6, lambda i: seen.append((fast.now_ns() - SIM_EPOCH_NS, slow_done[0])))
        fast.leave()

    slow_done = [0]

    def slow_step(i):
        time.sleep(0.05)  # wall time spent inside a window: simulated time must not pass meanwhile
        slow_done[0] = i + 1

    t = threading.Thread(target=run_fast)
    t.start()
    with pytest.raises(ClockEnded):
        _steps(slow, 100, slow_step)
    t.join()
    # When fast works in window i, slow has finished every window before i.
    assert [s for s in seen] == [(i * STEP_NS, i) for i in range(6)]


def test_a_participant_that_dies_is_dropped_and_the_others_go_on(make_rig):
    """As a crashed process on a rig: the survivors keep their time and react (stop the arms,
    end the episode); the authority names it, and what it sent after its last ack is dropped."""
    rig = make_rig(["runtime", "neck"], end_when_left=["runtime"])
    rt, neck = rig.clocks["runtime"], rig.clocks["neck"]
    pub = neck.publisher(rig.session_of("neck"), "agrt/x/state")
    got = []
    rt.subscribe(rig.session_of("runtime"), "agrt/x/state", lambda smp: got.append(rt._step))
    t = threading.Thread(target=_steps, args=(neck, 3, lambda i: pub.put(b"s")))
    t.start()
    _steps(rt, 3)
    t.join()
    rig.session_of("neck").close()  # no leave: the process is gone (its window-2 message unacked)
    _steps(rt, 300)  # simulated time goes on without it
    rt.leave()
    rig.thread.join(10)
    assert not rig.errors and rig.result["dropped"]["neck"]["last_ack"] == 1
    assert got == [1, 2]  # windows 0 and 1, each delivered in the next window; window 2's never acked


def test_a_participant_that_stops_acknowledging_halts_the_run_naming_it(make_rig):
    rig = make_rig(["runtime", "camera"], ack_timeout_s=1.0)
    rt, cam = rig.clocks["runtime"], rig.clocks["camera"]
    t = threading.Thread(target=_steps, args=(cam, 2))  # then it never sleeps again: stuck
    t.start()
    with pytest.raises(ClockError, match=r"\['camera'\] did not acknowledge within 1 s"):
        _steps(rt, 10_000)
    t.join()


def test_asyncio_runs_on_simulated_time_and_jobs_hold_the_window(make_rig):
    rig = make_rig(["runtime", "streamer"], end_when_left=["runtime"])
    rt, other = rig.clocks["runtime"], rig.clocks["streamer"]
    other_now = []
    t = threading.Thread(target=lambda: pytest.raises(ClockEnded, _steps, other, 10**6,
                                                       lambda i: other_now.append(other.now_ns())))
    t.start()

    async def episode():
        loop = asyncio.get_running_loop()
        t0 = rt.now_ns()
        w0 = time.monotonic()
        await asyncio.sleep(0.5)  # simulated: 250 windows
        slept_ns = rt.now_ns() - t0
        before = rt.now_ns()
        n_other = len(other_now)
        await asyncio.to_thread(time.sleep, 0.3)  # compute taking wall time takes no simulated time
        return slept_ns, rt.now_ns() - before, len(other_now) - n_other, loop.time(), time.monotonic() - w0

    loop = rt.new_event_loop()
    try:
        slept_ns, job_ns, other_steps, loop_t, wall_s = loop.run_until_complete(episode())
    finally:
        loop.close()
    rt.leave()
    t.join()
    assert slept_ns == 500_000_000 and job_ns == 0
    assert other_steps <= 1  # the other participant may finish the window it was in, no more
    assert loop_t == pytest.approx(0.5, abs=STEP_NS / 1e9)
    assert wall_s >= 0.3


def test_a_worker_waiting_on_a_condition_is_woken_by_a_delivery(make_rig):
    rig = make_rig(["runtime", "camera"], end_when_left=["runtime"])
    rt, cam = rig.clocks["runtime"], rig.clocks["camera"]
    pub = cam.publisher(rig.session_of("camera"), "agrt/x/frame")
    cond, frames = threading.Condition(), []

    def on_frame(sample):
        with cond:
            frames.append(rt.now_ns())
            cond.notify_all()

    rt.subscribe(rig.session_of("runtime"), "agrt/x/frame", on_frame)
    t = threading.Thread(target=lambda: pytest.raises(
        ClockEnded, _steps, cam, 10**6, lambda i: pub.put(b"f") if i == 50 else None))
    t.start()

    def wait_frame(timeout_s):
        with cond:
            ok = rt.wait_for(cond, lambda: bool(frames), timeout_s)
        return ok, rt.now_ns()

    async def episode():
        first = await asyncio.to_thread(wait_frame, 1.0)  # arrives at window 51
        frames.clear()
        second = await asyncio.to_thread(wait_frame, 0.2)  # nothing more: times out in simulated time
        return first, second

    loop = rt.new_event_loop()
    try:
        (ok1, t1), (ok2, t2) = loop.run_until_complete(episode())
    finally:
        loop.close()
    rt.leave()
    t.join()
    assert ok1 and t1 - SIM_EPOCH_NS == 51 * STEP_NS
    assert not ok2 and t2 - t1 == 200_000_000
