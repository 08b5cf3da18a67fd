"""The operator's side of live control (``agentcomm ctl``): one Zenoh query to a run's proxy.

The proxy answers on ``agentcomm/<run>/ctl/channel`` (agentcomm.roles.proxy, through
:meth:`agentcomm.transport.runtime.Runtime.answer`); what is asked and answered is in
agentcomm.protocol.live.  This module only opens a client session, asks, and waits, never
longer than the timeout given.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import zenoh

from agentcomm.transport.session import Endpoints, open_session


@dataclass(frozen=True)
class Answer:
    """One reply: its key and payload, or the error text the proxy replied with."""

    key: str
    payload: bytes | None
    error: str | None


def ask(ep: Endpoints, key: str, message: bytes, timeout: float) -> list[Answer]:
    """The replies to ``message`` queried on ``key`` within ``timeout`` s (none: no proxy
    answered; the caller says so).  A query that reaches no queryable yet (the session is
    still learning the routes) is asked again until the timeout."""
    deadline = time.monotonic() + timeout
    session = open_session(ep)
    try:
        while True:
            left = deadline - time.monotonic()
            if left <= 0:
                return []
            out = []
            for reply in session.get(key, payload=message, timeout=max(left, 0.1)):
                if reply.ok is not None:
                    out.append(Answer(str(reply.ok.key_expr), reply.ok.payload.to_bytes(), None))
                else:
                    out.append(Answer(key, None, reply.err.payload.to_string()))
            if out:
                return out
            time.sleep(min(0.2, max(deadline - time.monotonic(), 0)))
    except zenoh.ZError as exc:
        return [Answer(key, None, f"query failed: {exc}")]
    finally:
        session.close()
