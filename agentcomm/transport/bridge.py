"""Zenoh callbacks (on Zenoh's network thread) into the asyncio loop, in order, batched.

Zenoh has no asyncio API.  Every subscription of a process appends ``(bridge, item)`` to one
shared :class:`Inbox`; only the first item of an empty inbox schedules a wake-up of the loop
(``call_soon_threadsafe``), which then hands the whole batch to the handlers.  Batching the
wake-ups roughly doubles throughput compared with one ``call_soon_threadsafe`` per message.

Order is kept across keys, which the protocol relies on: the environment puts its last
``ctl/result`` before ``ctl/finished`` and ``ctl/stop``, and whoever handles the stop must
already have the results.  Two things would break it, so neither is done:

* zenoh-python's default runs each subscriber's callback on a thread of its own
  (``indirect=True``); under load the proxy then handled the stop before the result put
  before it and closed the recording without the last results (issue 9).  Callbacks here run
  on Zenoh's network thread (``indirect=False``), which hands over what one link brings in
  the order the sender put it.  The callback is a few lines under a lock, and every
  zenoh-python call that blocks releases the GIL, so holding that thread is safe.
* A wake-up per subscription would let one subscription's batch overtake another's earlier
  message; hence one inbox per process, not one list per subscription.
"""

from __future__ import annotations

import asyncio
import threading
import time
from collections.abc import Callable

import zenoh

Handler = Callable[..., None]


class Inbox:
    """The ordered hand-over from Zenoh's network thread to one asyncio loop."""

    def __init__(self, loop: asyncio.AbstractEventLoop) -> None:
        self.loop = loop
        self._items: list[tuple[Bridge, tuple]] = []
        self._lock = threading.Lock()
        self.closed = False
        self.last_batch = 0  # messages found waiting at the last wake-up (a queue depth)
        #: Called once the handlers have had a wake-up's messages (the runtime's flush: what
        #: they put goes out in this wake-up, not one loop iteration later; issue 11).
        self.after_drain: Callable[[], None] | None = None
        self.draining = False
        self.sent_at: float | None = None  # the send time of the stamped sample being handled

    def push(self, bridge: Bridge, item: tuple) -> None:
        """Queue ``item`` for ``bridge`` (any thread)."""
        with self._lock:
            self._items.append((bridge, item))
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
        self.draining = True
        try:
            for bridge, item in items:
                if self.closed:
                    return
                bridge.deliver(item)
        finally:
            self.draining = False
            if self.after_drain is not None and not self.closed:
                self.after_drain()


#: The most a sample's timestamp is trusted to be older than its arrival (s): beyond it the
#: sender's clock is taken to be off (another host), and the send time is the arrival less this.
MAX_AGE_S = 0.005


def sent_at(sample: zenoh.Sample) -> float:
    """When ``sample`` was put, on this process's monotonic clock (asyncio's ``loop.time()``):
    its timestamp (the sender's session stamps its puts; else the router stamps what it
    routes), at most :data:`MAX_AGE_S` before now and never after it; without a timestamp,
    now.  Called on Zenoh's network thread, as the sample comes in."""
    now = time.monotonic()
    ts = sample.timestamp
    if ts is None:
        return now
    age = time.time() - ts.get_time_as_ntp64().as_secs_f64()  # since the Unix epoch
    return now - min(max(age, 0.0), MAX_AGE_S)


class Bridge:
    """Delivers every sample of the subscribed keys to ``handler(key, payload)`` on the loop,
    in arrival order across every bridge of ``inbox``.  Exceptions of the handler go to
    ``on_error`` (default: re-raise).  ``stamped``: the send time of the sample being
    handled is ``inbox.sent_at`` (:func:`sent_at`) while the handler runs."""

    def __init__(self, inbox: Inbox, handler: Handler,
                 on_error: Callable[[BaseException], None] | None = None,
                 with_kind: bool = False, stamped: bool = False) -> None:
        self.inbox, self.handler, self.on_error = inbox, handler, on_error
        self.with_kind = with_kind  # handler(key, payload, deleted) for liveliness samples
        self.stamped = stamped
        self.received = 0

    def callback(self, sample: zenoh.Sample) -> None:
        """The Zenoh callback (Zenoh's network thread)."""
        if self.with_kind:
            item: tuple = (str(sample.key_expr), b"", sample.kind == zenoh.SampleKind.DELETE)
        elif self.stamped:
            item = (str(sample.key_expr), sample.payload.to_bytes(), sent_at(sample))
        else:
            item = (str(sample.key_expr), sample.payload.to_bytes())
        self.inbox.push(self, item)

    def deliver(self, item: tuple) -> None:
        """Hand ``item`` to the handler (on the loop)."""
        self.received += 1
        if self.stamped:
            self.inbox.sent_at, item = item[2], item[:2]
        try:
            self.handler(*item)
        except BaseException as exc:  # noqa: BLE001 - routed to the role's error path
            if self.on_error is None:
                raise
            self.on_error(exc)
        finally:
            self.inbox.sent_at = None

    def subscribe(self, session: zenoh.Session, key: str,
                  remote_only: bool = False) -> zenoh.Subscriber:
        """``remote_only``: not what this session puts itself."""
        origin = zenoh.Locality.REMOTE if remote_only else zenoh.Locality.ANY
        return session.declare_subscriber(key, self._direct(), allowed_origin=origin)

    def subscribe_liveliness(self, session: zenoh.Session, key: str) -> zenoh.Subscriber:
        self.with_kind = True
        return session.liveliness().declare_subscriber(key, self._direct(), history=True)

    def _direct(self) -> zenoh.handlers.Callback:
        """``callback`` run on Zenoh's network thread, in arrival order (module docstring)."""
        return on_network_thread(self.callback)


def on_network_thread(fn: Callable[[zenoh.Sample], None]) -> zenoh.handlers.Callback:
    """A subscriber's handler that runs ``fn`` on Zenoh's network thread, in arrival order
    (zenoh-python's default hands each sample to a thread of its own first)."""
    return zenoh.handlers.Callback(fn, indirect=False)
