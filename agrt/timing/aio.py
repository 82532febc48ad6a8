"""asyncio on simulated time: an event loop whose ``time()`` is the participant's simulated
clock and whose selector acknowledges the window when nothing is ready and no worker-thread
job runs (:meth:`agrt.timing.sim.SimClock.select`). Timers, ``asyncio.sleep``,
``asyncio.wait_for`` and ``asyncio.timeout`` then all run on simulated time unchanged.

Jobs go through the loop's default executor (``asyncio.to_thread``), which counts them: a
window is never acknowledged while perception, the policy or planning still computes.
"""

from __future__ import annotations

import asyncio
import concurrent.futures
import selectors

from agrt.timing.clock import NS_PER_S
from agrt.timing.protocol import SIM_EPOCH_NS


class _SimSelector(selectors.BaseSelector):
    def __init__(self, clock):
        self._clock = clock
        self._sel = selectors.DefaultSelector()

    def register(self, fileobj, events, data=None):
        return self._sel.register(fileobj, events, data)

    def unregister(self, fileobj):
        return self._sel.unregister(fileobj)

    def modify(self, fileobj, events, data=None):
        return self._sel.modify(fileobj, events, data)

    def select(self, timeout=None):
        return self._clock.select(self._sel, timeout)

    def get_map(self):
        return self._sel.get_map()

    def close(self):
        self._sel.close()


class CountingExecutor(concurrent.futures.ThreadPoolExecutor):
    """Thread pool whose jobs the simulated clock counts from submission to completion."""

    def __init__(self, clock, max_workers: int = 4):
        super().__init__(max_workers=max_workers, thread_name_prefix="agrt-sim-job")
        self._clock = clock

    def submit(self, fn, /, *args, **kwargs):
        workers = self._clock.workers
        workers.job_started()  # before the worker starts: the loop must not see idle first
        return super().submit(workers.run_job, fn, *args, **kwargs)


class SimEventLoop(asyncio.SelectorEventLoop):
    def __init__(self, clock):
        super().__init__(_SimSelector(clock))
        self._sim_clock = clock
        self.set_default_executor(CountingExecutor(clock))
        clock._wake = lambda: self.call_soon_threadsafe(lambda: None) if not self.is_closed() else None

    def time(self) -> float:
        """Simulated seconds since the simulated epoch (small numbers: exact float timers)."""
        return (self._sim_clock.now_ns() - SIM_EPOCH_NS) / NS_PER_S

    async def shutdown_default_executor(self, timeout=None):
        # Synchronously: waiting for the pool in a helper thread would let simulated time run
        # on while the runner closes, by however long that takes on the wall clock.
        ex = self._default_executor
        if ex is not None:
            ex.shutdown(wait=True)

    def close(self) -> None:
        self._sim_clock._wake = None
        super().close()


def run(coro, clock):
    """``asyncio.run(coro)`` on ``clock``'s event loop."""
    with asyncio.Runner(loop_factory=clock.new_event_loop) as runner:
        return runner.run(coro)
