"""``python -m agrt.streamer --rig <file>``: run the setpoint streamer process."""

from __future__ import annotations

import argparse
import logging
import sys

from agrt import timing
from agrt.signals import set_on_signals
from agrt.bus.session import Bus
from agrt.config import load_rig
from agrt.errors import AgrtError, ClockEnded
from agrt.runtime.assemble import build_arms, build_scene
from agrt.streamer.process import Streamer


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="agrt-streamer", description=__doc__)
    ap.add_argument("--rig", required=True)
    ap.add_argument("--linger-s", type=float, default=2.0,
                    help="after the runtime disappears, hold this long at rest, then exit")
    ap.add_argument("--state-timeout-s", type=float, default=15.0)
    ap.add_argument("--log-level", default="INFO")
    ap.add_argument("--sim-time", action="store_true",
                    help="run on the simulated clock (lockstep with drivers.sim_clock; participant 'streamer')")
    a = ap.parse_args(argv)
    timing.install_from_args("streamer", a.sim_time)
    logging.basicConfig(level=a.log_level, format="%(asctime)s streamer %(levelname)s %(message)s")
    try:
        rig = load_rig(a.rig)
        kin = build_arms(rig)
        scene = build_scene(rig, kin)
        guard_scene = build_scene(rig, kin, padding_m=rig.streamer.brake_padding_m)  # <= planner's
    except AgrtError as e:
        print(f"streamer: {e}", file=sys.stderr)
        return 2
    with Bus(rig.bus, "streamer") as bus:
        s = Streamer(rig, bus, kin, scene, linger_s=a.linger_s, guard_scene=guard_scene)
        set_on_signals(s.shutdown)
        try:
            s.wait_for_states(a.state_timeout_s)
            s.run()
        except ClockEnded:
            return 0
        except AgrtError as e:
            print(f"streamer: {e}", file=sys.stderr)
            return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
