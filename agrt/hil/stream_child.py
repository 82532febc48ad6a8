"""A stand-in for the runtime's setpoint stream, as its own process, for ``runtime_killed``:
it streams one cosine move to an arm and is SIGKILLed by the harness halfway.

    python -m agrt.hil.stream_child --rig-id R --base-port P --arm manip --q0-rad a,b,.. \
        --delta-rad a,b,.. --duration-s T --rate-hz 500 --deadline-s 0.05 --seq0 N
"""

from __future__ import annotations

import argparse
import sys

import numpy as np

from agrt.config.rig import BusConfig
from agrt.errors import AgrtError
from agrt.hil.client import ArmClient
from agrt.hil.motion import MAX_AMPLITUDE_RAD, cosine


def _vec(text: str) -> np.ndarray:
    v = np.array([float(x) for x in text.split(",")])
    if not np.all(np.isfinite(v)):
        raise argparse.ArgumentTypeError(f"non-finite value in {text!r}")
    return v


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m agrt.hil.stream_child", description=__doc__.split("\n\n")[0])
    ap.add_argument("--rig-id", required=True)
    ap.add_argument("--base-port", type=int, required=True)
    ap.add_argument("--arm", required=True)
    ap.add_argument("--q0-rad", type=_vec, required=True, help="start = the arm's commanded position")
    ap.add_argument("--delta-rad", type=_vec, required=True)
    ap.add_argument("--duration-s", type=float, required=True)
    ap.add_argument("--rate-hz", type=float, default=500.0)
    ap.add_argument("--deadline-s", type=float, default=0.05)
    ap.add_argument("--seq0", type=int, default=1)
    ap.add_argument("--record", help="file that receives one line 't_ns seq q...' per setpoint as it is put "
                                     "(line-buffered: what was sent survives a SIGKILL)")
    a = ap.parse_args(argv)
    if a.q0_rad.shape != a.delta_rad.shape or np.max(np.abs(a.delta_rad)) > MAX_AMPLITUDE_RAD + 1e-9:
        print(f"stream_child: --delta-rad must match --q0-rad and stay within {MAX_AMPLITUDE_RAD} rad",
              file=sys.stderr)
        return 2
    try:
        client = ArmClient(BusConfig(rig_id=a.rig_id, base_port=a.base_port), a.arm, role="hil_child")
    except AgrtError as e:
        print(f"stream_child: {e}", file=sys.stderr)
        return 1
    try:
        client.wait_state(lambda s: True, 10.0, "driver state")  # connected: setpoints will arrive
        client.seq = a.seq0 - 1
        print("streaming", flush=True)
        rec = open(a.record, "w", buffering=1) if a.record else None
        try:
            on_sent = None if rec is None else (
                lambda t_ns, seq, q: rec.write(f"{t_ns} {seq} {' '.join(repr(float(v)) for v in q)}\n"))
            client.stream(cosine(a.q0_rad, a.delta_rad, a.duration_s), a.duration_s, a.rate_hz, a.deadline_s,
                          on_sent=on_sent)
        finally:
            if rec is not None:
                rec.close()
        return 0
    except AgrtError as e:
        print(f"stream_child: {e}", file=sys.stderr)
        return 1
    finally:
        client.close()


if __name__ == "__main__":
    sys.exit(main())
