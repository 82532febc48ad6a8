"""A stereo camera process: reads a real source and publishes ``stereo_frame`` on the bus.

    python -m drivers.stereo_camera --rig R zed --conf SN12345.conf [--mode VGA] [--device 0] [--fps 30]
    python -m drivers.stereo_camera --rig R recording DIR [--speed 1.0] [--loop]

This is how a ZED Mini (UVC) or a recorded episode feeds ``agrt deploy`` (which reads stereo
frames from the bus, wherever the camera runs). ``--record DIR`` also records what is sent.
"""

from __future__ import annotations

import argparse
import logging
import sys
import threading
from dataclasses import replace

from agrt.signals import set_on_signals
from agrt.bus.session import Bus
from agrt.config import load_rig
from agrt.errors import AgrtError, PerceptionError
from agrt.perception.bus_source import publish_stereo

log = logging.getLogger("drivers.stereo_camera")


def open_source(a, rig):
    if a.source == "zed":
        from agrt.perception.zed import ZedCalibration, ZedUvcSource

        calib = ZedCalibration.parse(a.conf, a.mode)
        return ZedUvcSource(calib, device=a.device, fps=a.fps, camera=rig.camera.name,
                            latency_s=rig.camera.latency_s)
    from agrt.perception.recording import RecordingSource

    return RecordingSource(a.path, speed=a.speed)


def serve(source, bus: Bus, stop: threading.Event, timeout_s: float = 2.0, loop_again=None) -> int:
    """Publish frames until ``stop``; returns the number sent. Errors end the process loudly:
    the runtime then sees a silent camera and stops motion."""
    n, last_seq, seq_offset, first_seq = 0, -1, 0, None
    while not stop.is_set():
        try:
            fr = source.read(timeout_s)
        except PerceptionError as e:
            if loop_again is not None and "ended" in str(e).lower():
                source = loop_again()
                seq_offset = last_seq + 1 - (first_seq or 0)  # a looped recording goes on counting
                continue
            raise
        first_seq = fr.seq if first_seq is None else first_seq
        if seq_offset:
            fr = replace(fr, seq=fr.seq + seq_offset)
        publish_stereo(bus, fr)
        last_seq = fr.seq
        n += 1
    return n


def _parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="stereo_camera", description=__doc__.split("\n")[0])
    ap.add_argument("--rig", required=True)
    ap.add_argument("--record", help="also record what is published to this new directory")
    sub = ap.add_subparsers(dest="source", required=True)
    z = sub.add_parser("zed", help="ZED Mini over UVC")
    z.add_argument("--conf", required=True, help="factory calibration file SN<serial>.conf")
    z.add_argument("--mode", default="VGA", help="2K | FHD | HD | VGA")
    z.add_argument("--device", default=0, help="video device index or path")
    z.add_argument("--fps", type=int)
    r = sub.add_parser("recording", help="replay a recorded episode")
    r.add_argument("path")
    r.add_argument("--speed", type=float, default=1.0, help="1.0 = recorded timing")
    r.add_argument("--loop", action="store_true", help="start again at the end")
    return ap


def main(argv=None) -> int:
    a = _parser().parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(asctime)s stereo_camera %(levelname)s %(message)s")
    stop = threading.Event()
    set_on_signals(stop)
    try:
        rig = load_rig(a.rig)
        src = open_source(a, rig)
        if a.record:
            from agrt.perception.recording import RecordingTee

            src = RecordingTee(src, a.record)
        with Bus(rig.bus, "camera") as bus:
            again = (lambda: open_source(a, rig)) if getattr(a, "loop", False) else None
            n = serve(src, bus, stop, loop_again=again)
        log.info("published %d frames", n)
        return 0
    except AgrtError as e:
        print(f"stereo_camera: {e}", file=sys.stderr)
        return 1
    finally:
        if "src" in locals():
            src.close()


if __name__ == "__main__":
    sys.exit(main())
