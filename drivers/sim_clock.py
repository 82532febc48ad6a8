"""The simulator's clock authority as a process (docs/runtime.md "Simulated time").

    python -m drivers.sim_clock --rig R --participants runtime,streamer,manip,neck,camera
        [--step-ms 2] [--end-when-left runtime,streamer] [--ack-timeout-s 60] [--report F]

Advances simulated time in steps of ``--step-ms`` once every participant acknowledged the last;
ends the run when every participant of ``--end-when-left`` has left. Exit 0 at the end, 1 when
it halted the run (a participant died or stopped acknowledging; the reason is printed and sent
to every participant), 2 on bad arguments. ``--report`` gets a JSON summary: steps, simulated
and wall seconds, their ratio, and which participant held each step how long.
"""

from __future__ import annotations

import argparse
import json
import logging
import sys
import threading
from pathlib import Path

import zenoh

from agrt.bus.session import session_config
from agrt.config import load_rig
from agrt.config.rig import BusConfig
from agrt.errors import AgrtError, ClockError
from agrt.signals import set_on_signals
from agrt.timing.authority import Authority

log = logging.getLogger("drivers.sim_clock")


def _names(text: str) -> list[str]:
    return [n for n in (x.strip() for x in text.split(",")) if n]


def _parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="python -m drivers.sim_clock", description=__doc__.split("\n\n")[0])
    ap.add_argument("--rig", required=True, help="rig name or path (configs/rigs/*.yaml)")
    ap.add_argument("--participants", required=True, help="comma-separated participant names to wait for")
    ap.add_argument("--step-ms", type=float, default=2.0, help="simulated time per step (default 2 ms)")
    ap.add_argument("--end-when-left", default="", help="end the run once all of these have left")
    ap.add_argument("--ack-timeout-s", type=float, default=60.0,
                    help="wall seconds a participant may take for one step before the run halts")
    ap.add_argument("--start-timeout-s", type=float, default=120.0)
    ap.add_argument("--report", type=Path, help="JSON summary of the run")
    ap.add_argument("--rig-id", help="override bus.rig_id (tests)")
    ap.add_argument("--base-port", type=int, help="override bus.base_port (tests)")
    ap.add_argument("-v", "--verbose", action="store_true")
    return ap


def main(argv: list[str] | None = None) -> int:
    a = _parser().parse_args(argv)
    logging.basicConfig(level=logging.INFO if a.verbose else logging.WARNING,
                        format="%(asctime)s sim_clock %(levelname)s %(message)s")
    try:
        rig = load_rig(a.rig)
        over = {k: v for k, v in (("rig_id", a.rig_id), ("base_port", a.base_port)) if v is not None}
        bus = BusConfig(**{**rig.bus.model_dump(), **over})
        if not 0.1 <= a.step_ms <= 100.0:
            raise ClockError(f"--step-ms {a.step_ms} outside [0.1, 100] ms")
        names = _names(a.participants)
        if not names:
            raise ClockError("--participants names no participant")
    except AgrtError as e:
        print(f"sim_clock: {e}", file=sys.stderr)
        return 2
    stop = threading.Event()
    set_on_signals(stop)
    with zenoh.open(session_config(bus, "clock")) as session:
        auth = Authority(session, bus.rig_id, names, int(round(a.step_ms * 1e6)),
                         end_when_left=_names(a.end_when_left), ack_timeout_s=a.ack_timeout_s,
                         start_timeout_s=a.start_timeout_s)
        result: dict = {}

        def run() -> None:
            try:
                result.update(auth.run())
            except ClockError as e:
                result["error"] = str(e)

        t = threading.Thread(target=run, name="sim-clock", daemon=True)
        t.start()
        while t.is_alive() and not stop.is_set():
            t.join(0.2)
        if t.is_alive():
            auth.halt("the clock authority was stopped by a signal")
        auth.close()
    if stop.is_set() and t.is_alive():
        result["error"] = "stopped by a signal"
    if a.report:
        a.report.write_text(json.dumps(result, indent=1))
    if "error" in result:
        print(f"sim_clock: {result['error']}", file=sys.stderr)
        return 1
    log.info("simulated %.2f s in %.2f s (%.2fx)", result["sim_s"], result["wall_s"], result["sim_per_wall"])
    return 0


if __name__ == "__main__":
    sys.exit(main())
