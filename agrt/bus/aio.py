"""asyncio bridge: zenoh callbacks (network threads) -> an asyncio queue in the event loop."""

from __future__ import annotations

import asyncio
from typing import Any

from agrt import timing
from agrt.bus.session import Bus


class AsyncSubscription:
    """Typed subscription readable with ``await sub.get()`` or ``async for``.

    Bounded: when the consumer lags, the oldest message is dropped and counted (``dropped``),
    so a slow consumer always sees the newest data, never a growing backlog.
    """

    def __init__(self, bus: Bus, key: str, msg_cls, maxsize: int = 4, loop=None):
        self._loop = loop or asyncio.get_running_loop()
        self._queue: asyncio.Queue = asyncio.Queue(maxsize=maxsize)
        self.dropped = 0
        self.received = 0
        self.latest: Any = None
        bus.subscribe(key, msg_cls, self._on_msg)

    def _on_msg(self, msg) -> None:
        try:
            self._loop.call_soon_threadsafe(self._put, msg)
        except RuntimeError:  # loop closed during shutdown
            pass

    def _put(self, msg) -> None:
        self.received += 1
        self.latest = msg
        if self._queue.full():
            self._queue.get_nowait()
            self.dropped += 1
        self._queue.put_nowait(msg)

    async def get(self, timeout_s: float | None = None):
        if timeout_s is None:
            return await self._queue.get()
        return await timing.current().await_timeout(self._queue.get(), timeout_s)

    def get_nowait(self):
        """Newest queued message or None; drains older ones."""
        msg = None
        while not self._queue.empty():
            msg = self._queue.get_nowait()
        return msg

    def __aiter__(self):
        return self

    async def __anext__(self):
        return await self._queue.get()
