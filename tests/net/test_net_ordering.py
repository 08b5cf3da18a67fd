"""Order across keys: what one sender puts on several keys reaches the handlers in that order.

The protocol depends on it (the environment's last ``ctl/result`` before its ``ctl/stop``);
issue 9 found the proxy closing its recording without the last results because each
subscription ran on a thread of its own.  See agentcomm/transport/bridge.py.
"""

from __future__ import annotations

import asyncio
import threading

import pytest

from agentcomm.transport.bridge import Bridge, Inbox


def test_one_inbox_keeps_the_order_across_bridges() -> None:
    """A later message of bridge A must not overtake an earlier one of bridge B (one list
    and one wake-up per bridge would hand over A1, A3 before B2)."""
    loop = asyncio.new_event_loop()
    try:
        inbox = Inbox(loop)
        got: list[str] = []
        a = Bridge(inbox, lambda k, p: got.append(p.decode()))
        b = Bridge(inbox, lambda k, p: got.append(p.decode()))
        order = [(a, "1"), (b, "2"), (a, "3"), (b, "4"), (b, "5"), (a, "6")]
        for bridge, payload in order:
            inbox.push(bridge, ("k", payload.encode()))
        loop.run_until_complete(asyncio.sleep(0))  # one turn: the scheduled drain runs
        assert got == [p for _, p in order]
        assert inbox.last_batch == len(order) and (a.received, b.received) == (3, 3)
    finally:
        loop.close()


def test_pushes_from_another_thread_keep_their_order() -> None:
    loop = asyncio.new_event_loop()
    try:
        inbox = Inbox(loop)
        got: list[int] = []
        done = loop.create_future()
        n = 5000

        def handler(_key: str, payload: bytes) -> None:
            got.append(int(payload))
            if len(got) == n:
                done.set_result(None)

        bridges = [Bridge(inbox, handler) for _ in range(3)]

        def pusher() -> None:
            for i in range(n):
                inbox.push(bridges[i % 3], ("k", str(i).encode()))

        t = threading.Thread(target=pusher)
        t.start()
        loop.run_until_complete(asyncio.wait_for(done, 60))
        t.join(timeout=60)
        assert got == list(range(n))
    finally:
        loop.close()


def test_a_handler_error_goes_to_on_error_and_the_rest_is_delivered() -> None:
    loop = asyncio.new_event_loop()
    try:
        inbox = Inbox(loop)
        errors: list[BaseException] = []
        got: list[bytes] = []

        def bad(_k: str, _p: bytes) -> None:
            raise ValueError("boom")

        a = Bridge(inbox, bad, on_error=errors.append)
        b = Bridge(inbox, lambda k, p: got.append(p))
        inbox.push(a, ("k", b"x"))
        inbox.push(b, ("k", b"y"))
        loop.run_until_complete(asyncio.sleep(0))
        assert [str(e) for e in errors] == ["boom"] and got == [b"y"]
    finally:
        loop.close()


def test_zenoh_hands_over_two_keys_in_the_order_they_were_put() -> None:
    """Through real Zenoh sessions (a router and a client, as in ``up``): puts alternating
    between two keys, and the two subscriptions' handlers see them in put order."""
    zenoh = pytest.importorskip("zenoh")
    from agentcomm.transport.session import Endpoints, free_port, open_session

    port = free_port()
    router = open_session(Endpoints(mode="router", listen=(f"tcp/127.0.0.1:{port}",)))
    client = open_session(Endpoints(mode="client", connect=(f"tcp/127.0.0.1:{port}",)))
    loop = asyncio.new_event_loop()
    n = 2000
    try:
        inbox = Inbox(loop)
        got: list[int] = []
        done = loop.create_future()

        def handler(_key: str, payload: bytes) -> None:
            got.append(int(payload))
            if len(got) == n:
                done.set_result(None)

        subs = [Bridge(inbox, handler).subscribe(client, f"order/{k}") for k in ("a", "b")]
        # The client's subscriptions reach the router before its puts are routed: wait
        # for the router to see them (bounded; a put before that would be unrouted).
        deadline = loop.time() + 30
        pub_a = router.declare_publisher("order/a")
        pub_b = router.declare_publisher("order/b")
        while not (pub_a.matching_status.matching and pub_b.matching_status.matching):
            assert loop.time() < deadline, "the client's subscriptions never reached the router"
            loop.run_until_complete(asyncio.sleep(0.01))
        for i in range(n):
            key = "order/a" if i % 2 == 0 else "order/b"
            router.put(key, str(i).encode(), congestion_control=zenoh.CongestionControl.BLOCK,
                       express=True)
        loop.run_until_complete(asyncio.wait_for(done, 60))
        assert got == list(range(n))
        for s in subs:
            s.undeclare()
        pub_a.undeclare()
        pub_b.undeclare()
    finally:
        client.close()
        router.close()
        loop.close()
