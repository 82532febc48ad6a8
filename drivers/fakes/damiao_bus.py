"""Simulated Damiao motors on a python-can bus: the hardware boundary of the YAM driver's tests.

:class:`DamiaoBus` owns one python-can ``Bus`` and a thread that answers every frame sent to
a motor's command id with that motor's feedback frame (one :class:`SimMotor` per id), and
that advances every motor's physics and 400 ms command timeout even when nothing arrives.
Tests inject errors, temperatures and missing motors, and read back every command a motor
received (:meth:`records`).

Which python-can interface:
- ``virtual`` (in-process tests): python-can's virtual bus only connects ``Bus`` objects of
  the same channel name *in one process*; use a channel name unique per test.
- ``udp_multicast`` (driver and fake in separate processes): frames travel as UDP datagrams
  to a multicast group (the ``channel``, e.g. ``239.74.0.1``) and a port; every socket on the
  host bound to that port receives them, so use a port unique per test. Sent with hop limit 0
  (loopback only: the simulated bus never leaves this host). A sender also receives its own
  frames; both ends filter by arbitration id.

    python -m drivers.fakes.damiao_bus --channel 239.74.0.1 --interface udp_multicast --port 43200 \
        [--q0-rad 0,1.2,...] [--missing 7]
"""

from __future__ import annotations

import argparse
import sys
import threading
from typing import Iterable

import can

from agrt import timing
from agrt.signals import set_on_signals
from agrt.errors import DriverError
from drivers import damiao as dm
from drivers.damiao_chain import open_bus
from drivers.fakes.damiao_sim import CommandRecord, SimMotor

POLL_S = 0.002  # longest wait for a frame before the physics/timeouts advance anyway


class DamiaoBus:
    """Simulated motors ``[(can_id, type_name, q0_rad), ...]`` answering on ``channel``."""

    def __init__(self, channel: str, motors: Iterable[tuple[int, str, float]], *, interface: str = "virtual",
                 port: int | None = None, timeout_s: float = 0.4, q_limits_rad: dict | None = None):
        t = timing.wall_monotonic_s()
        self.motors = {cid: SimMotor(cid, tn, q0, timeout_s=timeout_s, t_s=t,
                                     q_limits_rad=(q_limits_rad or {}).get(cid)) for cid, tn, q0 in motors}
        self.channel, self.interface = channel, interface
        self._bus = open_bus(interface, channel, port)
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self.frames_in = self.frames_out = 0
        self._thread = threading.Thread(target=self._run, name=f"damiao-sim-{channel}", daemon=True)
        self._thread.start()

    # ------------------------------------------------------------------ test controls
    def motor(self, can_id: int) -> SimMotor:
        return self.motors[can_id]

    def inject_error(self, can_id: int, code: int) -> None:
        with self._lock:
            self.motors[can_id].inject_error(code)

    def set_temperature(self, can_id: int, t_mos_c: int, t_rotor_c: int) -> None:
        with self._lock:
            m = self.motors[can_id]
            m.t_mos_c, m.t_rotor_c = t_mos_c, t_rotor_c

    def set_silent(self, can_id: int, silent: bool = True) -> None:
        """A motor that stops answering (unpowered, cable off) or comes back."""
        with self._lock:
            self.motors[can_id].silent = silent

    def records(self, can_id: int) -> list[CommandRecord]:
        """Every MIT command motor ``can_id`` received, in order (copy)."""
        with self._lock:
            return list(self.motors[can_id].records)

    def specials(self, can_id: int) -> list[tuple[float, str]]:
        with self._lock:
            return list(self.motors[can_id].specials)

    def snapshot(self) -> dict[int, tuple[float, float, int, bool]]:
        """``{can_id: (p_rad, v_rad_s, status, enabled)}`` at this moment (physics advanced)."""
        t = timing.wall_monotonic_s()
        with self._lock:
            out = {}
            for cid, m in self.motors.items():
                m.advance(t)
                out[cid] = (m.p, m.v, m.status, m.enabled)
            return out

    # ------------------------------------------------------------------ lifecycle
    def close(self) -> None:
        self._stop.set()
        self._thread.join(2.0)
        self._bus.shutdown()

    def __enter__(self) -> "DamiaoBus":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def _run(self) -> None:
        by_cmd_id = {cid + dm.MIT_OFFSET: cid for cid in self.motors}
        while not self._stop.is_set():
            try:
                msg = self._bus.recv(POLL_S)
            except can.CanError:
                if self._stop.is_set():
                    return
                raise
            t = timing.wall_monotonic_s()
            reply = None
            with self._lock:
                if msg is not None and not msg.is_extended_id and msg.arbitration_id in by_cmd_id:
                    cid = by_cmd_id[msg.arbitration_id]
                    self.frames_in += 1
                    reply = self.motors[cid].on_frame(bytes(msg.data), t)
                else:
                    for m in self.motors.values():  # timeouts fire without traffic too
                        m.advance(t)
            if reply is not None:
                self._bus.send(can.Message(arbitration_id=cid + dm.FEEDBACK_OFFSET, data=reply,
                                           is_extended_id=False))
                self.frames_out += 1


def yam_motors(q0_rad: list[float] | None = None) -> list[tuple[int, str, float]]:
    """The YAM chain (six joints + gripper) at ``q0_rad`` (7 values; default all 0)."""
    q0 = q0_rad or [0.0] * len(dm.YAM_CHAIN)
    if len(q0) != len(dm.YAM_CHAIN):
        raise DriverError(f"YAM chain has {len(dm.YAM_CHAIN)} motors; got {len(q0)} initial positions")
    return [(m.can_id, m.type_name, q) for m, q in zip(dm.YAM_CHAIN, q0)]


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m drivers.fakes.damiao_bus", description=__doc__.split("\n\n")[0])
    ap.add_argument("--channel", required=True, help="virtual channel name or udp_multicast group address")
    ap.add_argument("--interface", default="udp_multicast", choices=("udp_multicast", "virtual"))
    ap.add_argument("--port", type=int, help="udp_multicast port (unique per test)")
    ap.add_argument("--q0-rad", help="initial motor positions, 7 comma-separated values")
    ap.add_argument("--missing", type=lambda s: int(s, 0), action="append", default=[], help="CAN id not answering")
    args = ap.parse_args(argv)
    q0 = [float(x) for x in args.q0_rad.split(",")] if args.q0_rad else None
    stop = threading.Event()
    set_on_signals(stop)
    with DamiaoBus(args.channel, yam_motors(q0), interface=args.interface, port=args.port) as sim:
        for cid in args.missing:
            sim.set_silent(cid)
        print(f"damiao_bus: {len(sim.motors)} motors on {args.interface} {args.channel}", flush=True)
        stop.wait()
    return 0


if __name__ == "__main__":
    sys.exit(main())
