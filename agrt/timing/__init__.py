"""One clock, one timing core: the clock interface (wall or simulated), the rate loop of the
streamer and the drivers, lockstep simulated time and asyncio on it (docs/runtime.md)."""

from agrt.timing.clock import (  # noqa: F401
    NS_PER_S, Clock, WallClock, asleep, cpu_s, current, install, monotonic_ns, monotonic_s, now_ns, perf_s,
    sleep_s, wall_monotonic_s, wall_ns, wall_sleep_s,
)


def run_async(coro):
    """``asyncio.run(coro)`` on the installed clock's event loop."""
    from agrt.timing.aio import run

    return run(coro, current())


def install_from_args(name: str, sim_time: bool):
    """The clock of a process started with (or without) ``--sim-time``: participant ``name``."""
    if sim_time:
        from agrt.timing.sim import SimClock

        return install(SimClock(name))
    return current()
