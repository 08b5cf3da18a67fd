"""Zenoh callbacks (on Zenoh's threads) into the asyncio loop, with batched wake-ups.

Zenoh has no asyncio API.  A callback appends ``(key, payload)`` to a list; only the first
item of an empty list schedules a wake-up of the loop (``call_soon_threadsafe``), which then
handles the whole batch.  Batching the wake-ups roughly doubles throughput compared with one
``call_soon_threadsafe`` per message.
"""

from __future__ import annotations

import asyncio
import threading
from collections.abc import Callable

import zenoh

Handler = Callable[..., None]


class Bridge:
    """Delivers every sample of the subscribed keys to ``handler(key, payload)`` on the loop,
    in arrival order.  Exceptions of the handler go to ``on_error`` (default: re-raise)."""

    def __init__(self, loop: asyncio.AbstractEventLoop, handler: Handler,
                 on_error: Callable[[BaseException], None] | None = None,
                 with_kind: bool = False) -> None:
        self.loop, self.handler, self.on_error = loop, handler, on_error
        self.with_kind = with_kind  # handler(key, payload, deleted) for liveliness samples
        self._items: list[tuple] = []
        self._lock = threading.Lock()
        self.closed = False
        self.received = 0
        self.last_batch = 0  # messages found waiting at the last wake-up (a queue depth)

    def callback(self, sample: zenoh.Sample) -> None:
        """The Zenoh callback (any thread)."""
        if self.with_kind:
            item = (str(sample.key_expr), b"", sample.kind == zenoh.SampleKind.DELETE)
        else:
            item = (str(sample.key_expr), sample.payload.to_bytes())
        with self._lock:
            self._items.append(item)
            first = len(self._items) == 1
        if first and not self.closed:
            try:
                self.loop.call_soon_threadsafe(self._drain)
            except RuntimeError:  # loop already closed: we are shutting down
                self.closed = True

    def _drain(self) -> None:
        with self._lock:
            items, self._items = self._items, []
        self.last_batch = len(items)
        for item in items:
            if self.closed:
                return
            self.received += 1
            try:
                self.handler(*item)
            except BaseException as exc:  # noqa: BLE001 - routed to the role's error path
                if self.on_error is None:
                    raise
                self.on_error(exc)

    def subscribe(self, session: zenoh.Session, key: str) -> zenoh.Subscriber:
        return session.declare_subscriber(key, self.callback)

    def subscribe_liveliness(self, session: zenoh.Session, key: str) -> zenoh.Subscriber:
        self.with_kind = True
        return session.liveliness().declare_subscriber(key, self.callback, history=True)
