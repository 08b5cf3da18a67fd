"""replay --play: the recorded deliveries go out on Zenoh, in order, with recorded timing."""

from __future__ import annotations

import threading
import time

import pytest

from agentcomm.record.play import deliveries, play

pytestmark = pytest.mark.net


def test_play_publishes_every_delivery_in_time(nav_loss):
    from agentcomm.transport.session import endpoints, free_port, open_session

    endpoint = f"tcp/127.0.0.1:{free_port()}"
    rows = deliveries(nav_loss)
    got: list[tuple[str, bytes, float]] = []
    lock = threading.Lock()
    done = threading.Event()

    def on_sample(sample) -> None:
        with lock:
            got.append((str(sample.key_expr), sample.payload.to_bytes(), time.monotonic()))
            if len(got) == len(rows):
                done.set()

    session = open_session(endpoints([endpoint], None))
    try:
        sub = session.declare_subscriber("agentcomm/played/rx/**", on_sample)
        rate = 20.0
        t0 = time.monotonic()
        n = play(nav_loss, rate=rate, run="played", connect=[endpoint])
        elapsed = time.monotonic() - t0
        assert done.wait(10), f"{len(got)} of {len(rows)} received"
        sub.undeclare()
    finally:
        session.close()
    assert n == len(rows) > 0
    assert [g[1] for g in got] == [r[2] for r in rows]  # same bytes, same order
    assert {g[0] for g in got} == {f"agentcomm/played/rx/{a}" for a in range(4)}
    span = (rows[-1][0] - rows[0][0]) / 1e9 / rate
    assert elapsed >= 0.9 * span  # recorded timing, sped up by the rate
    # --start-offset skips the beginning.
    assert len(deliveries(nav_loss, start_offset=span * rate / 2)) < len(rows)


def test_cli_play(nav_loss):
    from typer.testing import CliRunner

    from agentcomm.cli import app
    from agentcomm.transport.session import endpoints, free_port, open_session

    endpoint = f"tcp/127.0.0.1:{free_port()}"
    n_want = len(deliveries(nav_loss))
    count = {"n": 0}
    session = open_session(endpoints([endpoint], None))
    try:
        sub = session.declare_subscriber("agentcomm/cli/rx/**",
                                         lambda s: count.__setitem__("n", count["n"] + 1))
        res = CliRunner().invoke(app, ["replay", str(nav_loss), "--play", "--rate", "100",
                                       "--run", "cli", "--connect", endpoint])
        deadline = time.monotonic() + 10
        while count["n"] < n_want and time.monotonic() < deadline:
            time.sleep(0.05)
        sub.undeclare()
    finally:
        session.close()
    assert res.exit_code == 0, res.output
    assert f"published {n_want:,} deliveries" in res.output and count["n"] == n_want
    res = CliRunner().invoke(app, ["replay", str(nav_loss), "--play", "--rate", "0"])
    assert res.exit_code == 2 and "--rate 0.0 must be > 0" in res.output


def test_play_loops(nav_loss):
    from agentcomm.transport.session import endpoints, free_port, open_session

    endpoint = f"tcp/127.0.0.1:{free_port()}"
    count = {"n": 0}
    session = open_session(endpoints([endpoint], None))
    try:
        sub = session.declare_subscriber("agentcomm/looped/rx/**",
                                         lambda s: count.__setitem__("n", count["n"] + 1))
        n = play(nav_loss, rate=1000, run="looped", connect=[endpoint], loop=True, loops=2,
                 start_offset=1.0)
        deadline = time.monotonic() + 10
        while count["n"] < n and time.monotonic() < deadline:
            time.sleep(0.05)
        sub.undeclare()
    finally:
        session.close()
    assert n == 2 * len(deliveries(nav_loss, start_offset=1.0)) == count["n"]
