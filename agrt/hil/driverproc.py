"""The driver under test as a child process: ``python -m <module> --rig R --arm A --robot X
--rig-id I --base-port P --exit-when-parent-dies [driver args...]``.

The module comes from ``drivers.registry.KNOWN_MODULES`` (a table; no driver module is
imported here). The child also gets SIGTERM when the harness dies (PR_SET_PDEATHSIG) so a
crashed harness never leaves a driver behind; its output goes to ``<out>/driver.log``.
"""

from __future__ import annotations

import ctypes
import os
import signal
import subprocess
import sys
from pathlib import Path

from agrt import timing
from agrt.config.load import REPO_ROOT
from agrt.errors import ConfigError, DriverError

PR_SET_PDEATHSIG = 1


def die_with_parent() -> None:
    """preexec_fn: SIGTERM this child when its parent exits (Linux; elsewhere a no-op)."""
    try:
        ctypes.CDLL("libc.so.6", use_errno=True).prctl(PR_SET_PDEATHSIG, signal.SIGTERM)
    except OSError:
        pass


def driver_module(kind: str) -> str:
    from drivers.registry import KNOWN_MODULES  # the table only; the driver module is not imported

    if kind not in KNOWN_MODULES:
        raise ConfigError(f"--driver {kind!r}: unknown driver kind; known kinds: {sorted(KNOWN_MODULES)}")
    return KNOWN_MODULES[kind]


class DriverProcess:
    """Start, kill and restart one driver process with a fixed command line."""

    def __init__(self, kind: str, rig_path: Path, arm: str, robot: str, rig_id: str, base_port: int,
                 extra_args: list[str], log_path: Path):
        self.kind = kind
        self.argv = [sys.executable, "-m", driver_module(kind), "--rig", str(rig_path), "--arm", arm,
                     "--robot", robot, "--rig-id", rig_id, "--base-port", str(base_port),
                     "--exit-when-parent-dies", *extra_args]
        self.log_path = log_path
        self.proc: subprocess.Popen | None = None
        self.starts = 0

    def start(self) -> None:
        if self.running():
            raise DriverError(f"driver process {self.proc.pid} is already running")
        self.log_path.parent.mkdir(parents=True, exist_ok=True)
        log = open(self.log_path, "ab")
        log.write(f"--- start {self.starts + 1}: {' '.join(self.argv)}\n".encode())
        log.flush()
        try:
            self.proc = subprocess.Popen(self.argv, cwd=REPO_ROOT, stdout=log, stderr=subprocess.STDOUT,
                                         env=dict(os.environ, PYTHONUNBUFFERED="1"), preexec_fn=die_with_parent)
        finally:
            log.close()
        self.starts += 1

    def running(self) -> bool:
        return self.proc is not None and self.proc.poll() is None

    def check_alive(self) -> None:
        """DriverError with the exit code and the log's tail if the process has exited."""
        if self.proc is not None and self.proc.poll() is not None:
            raise DriverError(f"driver process ({self.kind}) exited with code {self.proc.returncode}; "
                              f"last output:\n{self.tail()}")

    def kill(self) -> None:
        """SIGKILL (no chance to stop the arm itself: what the restart scenario wants)."""
        if self.running():
            self.proc.kill()
        if self.proc is not None:
            self.proc.wait()

    def stop(self, timeout_s: float = 5.0) -> int | None:
        """SIGTERM (the driver decelerates, disables and closes), SIGKILL after ``timeout_s``."""
        if self.proc is None:
            return None
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)
            try:
                self.proc.wait(timeout_s)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()
        return self.proc.returncode

    def tail(self, n_chars: int = 2000) -> str:
        try:
            return self.log_path.read_text(errors="replace")[-n_chars:]
        except OSError:
            return "(no driver log)"


def wait_until(pred, timeout_s: float, what: str, proc: DriverProcess | None = None) -> None:
    """Poll ``pred`` every ms; DriverError naming ``what`` (and a dead driver) on timeout."""
    deadline = timing.wall_monotonic_s() + timeout_s
    while not pred():
        if proc is not None:
            proc.check_alive()
        if timing.wall_monotonic_s() > deadline:
            raise DriverError(f"{what} not seen within {timeout_s:.1f} s")
        timing.wall_sleep_s(0.001)
