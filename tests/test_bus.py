"""Bus: codec round trips, validation of bad messages, real zenoh loopback delivery."""

from __future__ import annotations

import threading
import time

import msgpack
import numpy as np
import pytest

from agrt.bus.aio import AsyncSubscription
from agrt.bus.codec import PROTOCOL_VERSION, pack
from agrt.bus.messages import ArmState, JointPlanMsg, RgbdFrame, Setpoint
from agrt.bus.session import Bus
from agrt.errors import BusError, DecodeError


def _setpoint(**kw):
    d = dict(arm="manip", seq=3, t_ns=10, deadline_ns=20, q_rad=np.zeros(6),
             dq_rad_s=np.zeros(6), ddq_rad_s2=np.zeros(6), gripper_m=0.04, plan_id=1)
    d.update(kw)
    return Setpoint(**d)


def test_setpoint_round_trip():
    sp = _setpoint(q_rad=np.arange(6.0))
    out = Setpoint.decode(sp.encode())
    np.testing.assert_array_equal(out.q_rad, np.arange(6.0))
    assert out.seq == 3 and out.gripper_m == 0.04 and out.arm == "manip"


def test_gripper_none_round_trip():
    assert Setpoint.decode(_setpoint(gripper_m=None).encode()).gripper_m is None


@pytest.mark.parametrize(
    "mutate, needle",
    [
        (lambda b: b.update(v=PROTOCOL_VERSION + 1), "protocol version"),
        (lambda b: b.update(type="arm_state"), "expected message type"),
        (lambda b: b.pop("seq"), "missing field 'seq'"),
        (lambda b: b.update(extra=1), "unknown field"),
        (lambda b: b.update(seq=-1), "outside"),
        (lambda b: b.update(seq="3"), "expected int"),
    ],
)
def test_setpoint_rejects_bad_envelope(mutate, needle):
    body = msgpack.unpackb(_setpoint().encode(), raw=False)
    mutate(body)
    with pytest.raises(DecodeError, match=needle):
        Setpoint.decode(msgpack.packb(body, use_bin_type=True))


def test_rejects_nan_wrong_shape_wrong_dtype():
    with pytest.raises(DecodeError, match="non-finite value at index \\(2,\\)"):
        q = np.zeros(6)
        q[2] = np.nan
        Setpoint.decode(_setpoint(q_rad=q).encode())
    with pytest.raises(DecodeError, match="dim 0 is 5 but 'n' is 6"):
        Setpoint.decode(_setpoint(dq_rad_s=np.zeros(5)).encode())
    with pytest.raises(DecodeError, match="not of kind 'f'"):
        Setpoint.decode(_setpoint(q_rad=np.zeros(6, dtype=np.int64)).encode())
    with pytest.raises(DecodeError, match="not valid msgpack"):
        Setpoint.decode(b"\xc1garbage")
    with pytest.raises(DecodeError, match="do not match shape"):
        body = msgpack.unpackb(_setpoint().encode(), raw=False)
        body["q_rad"]["data"] = body["q_rad"]["data"][:-8]
        Setpoint.decode(msgpack.packb(body, use_bin_type=True))


def test_array_dtype_not_allowed_and_no_pickle():
    with pytest.raises(DecodeError, match="cannot encode dtype"):
        _setpoint(q_rad=np.zeros(6, dtype=np.complex128)).encode()
    with pytest.raises(TypeError):
        pack("setpoint", {"q": object()})


def test_rgbd_frame_round_trip():
    f = RgbdFrame(camera="head", seq=1, t_exposure_ns=5, K=np.eye(3),
                  rgb=np.zeros((4, 5, 3), np.uint8), depth_m=np.ones((4, 5), np.float32))
    g = RgbdFrame.decode(f.encode())
    assert g.rgb.shape == (4, 5, 3) and g.depth_m.dtype == np.float32
    with pytest.raises(DecodeError, match="dim 1 is 6 but 'w' is 5"):
        RgbdFrame.decode(RgbdFrame(camera="head", seq=1, t_exposure_ns=5, K=np.eye(3),
                                   rgb=np.zeros((4, 5, 3), np.uint8),
                                   depth_m=np.ones((4, 6), np.float32)).encode())


def test_joint_plan_validation():
    q = np.full((2, 3, 7), np.nan)
    q[0, :, :6] = 0.1
    q[1, :, :6] = 0.2
    msg = JointPlanMsg(plan_id=1, t_obs_ns=0, arms=["manip", "neck"], t_ns=np.array([1, 2, 3]),
                       q_rad=q, dof=np.array([6, 6]), gripper_m=np.full((2, 3), np.nan))
    out = JointPlanMsg.decode(msg.encode())
    assert out.arm_q("neck").shape == (3, 6)
    msg.t_ns = np.array([1, 3, 2])
    with pytest.raises(DecodeError, match="strictly increasing"):
        JointPlanMsg.decode(msg.encode())
    msg.t_ns = np.array([1, 2, 3])
    msg.dof = np.array([7, 6])
    with pytest.raises(DecodeError, match="non-finite q"):
        JointPlanMsg.decode(msg.encode())


def test_loopback_delivery_and_decode_errors_counted(bus_cfg):
    got = []
    ev = threading.Event()
    with Bus(bus_cfg, "manip") as a, Bus(bus_cfg, "streamer") as b:
        key = a.keys.setpoint("manip")
        a.subscribe(key, Setpoint, lambda m: (got.append(m), ev.set()))
        pub = b.publisher(key, realtime=True)
        deadline = time.time() + 5
        while not ev.is_set() and time.time() < deadline:
            pub.put(b"not msgpack at all")
            pub.put(_setpoint().encode())
            ev.wait(0.05)
        assert got and got[0].seq == 3
        # The link is up now: garbage must be counted and must not stop later deliveries.
        n = len(got)
        while (a.decode_errors < 1 or len(got) <= n) and time.time() < deadline + 5:
            pub.put(b"not msgpack at all")
            pub.put(_setpoint().encode())
            time.sleep(0.02)
        assert a.decode_errors >= 1 and "not valid msgpack" in a.last_decode_error
        assert len(got) > n


def test_polled_subscription_returns_samples_in_order_and_counts_bad_ones(bus_cfg):
    """``subscribe_polled``: nothing is decoded until ``poll()``; then the good samples come back
    in order on the caller's thread, garbage counted, and the ring keeps only the newest."""
    with Bus(bus_cfg, "streamer") as a, Bus(bus_cfg, "manip") as b:
        key = a.keys.state("manip")
        poll = a.subscribe_polled(key, Setpoint, capacity=4)
        pub = b.publisher(key, realtime=True)
        deadline = time.time() + 5
        while not poll() and time.time() < deadline:  # until the link is up
            pub.put(_setpoint(seq=0).encode())
            time.sleep(0.02)
        for seq in range(1, 7):
            pub.put(_setpoint(seq=seq).encode())
        pub.put(b"not msgpack at all")
        time.sleep(0.3)  # all seven delivered into the ring before the first poll
        got: list = []
        while (not got or got[-1].seq < 6 or a.decode_errors < 1) and time.time() < deadline + 5:
            time.sleep(0.05)
            got += poll()
        assert got[-1].seq == 6 and [m.seq for m in got] == sorted(m.seq for m in got)
        assert len(got) <= 4  # the ring dropped the oldest
        assert a.decode_errors == 1 and "not valid msgpack" in a.last_decode_error


def test_query_and_liveliness(bus_cfg):
    changes = []
    with Bus(bus_cfg, "neck") as a, Bus(bus_cfg, "runtime") as b:
        a.queryable(a.keys.info("neck"), lambda p: b"pong:" + p)
        b.watch_alive(b.keys.alive("neck"), lambda k, alive: changes.append(alive))
        tok = a.alive_token(a.keys.alive("neck"))
        deadline = time.time() + 5
        reply = None
        while time.time() < deadline:
            try:
                reply = b.query(b.keys.info("neck"), b"ping", timeout_s=0.5)
                break
            except BusError:
                time.sleep(0.05)
        assert reply == b"pong:ping"
        while True not in changes and time.time() < deadline:
            time.sleep(0.01)
        tok.undeclare()
        while False not in changes and time.time() < deadline:
            time.sleep(0.01)
        assert changes[:1] == [True] and False in changes
        with pytest.raises(BusError, match="no reply"):
            b.query(b.keys.info("nobody"), timeout_s=0.2)


def test_asyncio_bridge_keeps_newest(bus_cfg):
    import asyncio

    async def main():
        with Bus(bus_cfg, "runtime") as a, Bus(bus_cfg, "manip") as b:
            sub = AsyncSubscription(a, a.keys.state("manip"), ArmState, maxsize=2)
            pub = b.publisher(b.keys.state("manip"))
            st = ArmState(arm="manip", seq=0, t_ns=1, q_rad=np.zeros(6), dq_rad_s=np.zeros(6),
                          effort=np.zeros(6), gripper_m=None, mode="idle")
            for _ in range(100):  # wait for the link
                pub.put(st.encode())
                try:
                    await sub.get(timeout_s=0.05)
                    break
                except asyncio.TimeoutError:
                    pass
            for i in range(1, 11):
                st.seq = i
                pub.put(st.encode())
            await asyncio.sleep(0.3)
            newest = sub.get_nowait()
            assert newest is not None and newest.seq == 10
            assert sub.dropped >= 1

    asyncio.run(main())


def test_refuses_non_loopback_host():
    from agrt.config.rig import BusConfig
    from agrt.bus.session import session_config

    with pytest.raises(BusError, match="only loopback"):
        session_config(BusConfig(host="0.0.0.0"), "manip")
