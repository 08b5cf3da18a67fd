"""The realtime clock: wall-clock steps, latency held on real timers in the proxy.

* NAV under a step-expressed impairment (D4 async, in steps) agrees with lockstep within the
  95 % confidence intervals.
* Under ``--latency-ms`` the one-way delay through the proxy, measured by an independent
  Zenoh subscriber that sees every copy on ``tx/*`` and again on ``rx/*``, matches the setting
  (p50 and p99 errors are printed; run with ``-s`` to see them).
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import threading
import time

import numpy as np
import pytest

from agentcomm.bench.conditions import BenchSettings
from agentcomm.bench.sweep import run_bench
from agentcomm.settings import ChannelSettings

pytestmark = [pytest.mark.net, pytest.mark.slow]


def test_realtime_agrees_with_lockstep_under_async(no_orphans) -> None:
    from net_helpers import agentcomm_up

    _, doc, _ = agentcomm_up("--task", "nav", "--method", "full", "--async-steps", "2",
                             "--episodes", "12", "--concurrency", "6", "--clock", "realtime",
                             "--no-record")
    ref = run_bench(BenchSettings(tasks=("nav",), methods=("full",),
                                  channel=ChannelSettings(async_steps=2), episodes=12))
    for rt, ls in zip(doc["summary"], ref.summary, strict=True):
        assert rt["condition"] == ls.condition
        gap = abs(rt["mean"] - ls.mean)
        print(f"realtime {rt['condition']}: {rt['mean']:.1f} ± {rt['ci95']:.1f}, "
              f"lockstep {ls.mean:.1f} ± {ls.ci95:.1f}")
        assert gap <= rt["ci95"] + ls.ci95 + 1e-9, (rt, ls)


def test_latency_through_the_proxy_matches_the_setting(no_orphans) -> None:
    from agentcomm.protocol.framing import is_frame, unpack_frame
    from agentcomm.transport.keys import Keys, new_run_id
    from agentcomm.transport.session import endpoints, free_port, open_session
    from agentcomm.wire import Header, Kind

    latency_ms = 100.0
    run, endpoint = new_run_id(), f"tcp/127.0.0.1:{free_port()}"
    up = subprocess.Popen(
        [sys.executable, "-m", "agentcomm.cli", "up", "--task", "nav", "--method", "full",
         "--latency-ms", str(latency_ms), "--episodes", "3", "--concurrency", "3",
         "--clock", "realtime", "--run", run, "--listen", endpoint, "--json", "--no-record"],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
        env={**os.environ, "COLUMNS": "200"})
    sent: dict[tuple, float] = {}
    delays: dict[tuple, list[float]] = {"clean": [], "latency": []}
    lock = threading.Lock()
    keys = Keys(run)
    episode_condition: dict[int, str] = {}

    def on_sample(sample) -> None:
        now = time.monotonic()
        raw = sample.payload.to_bytes()
        for msg in (unpack_frame(raw) if is_frame(raw) else [raw]):
            on_message(str(sample.key_expr), Header.unpack(msg), now)

    def on_message(key: str, h, now: float) -> None:
        if h.kind is not Kind.DATA:
            return
        ident = (h.episode, h.sender, h.receiver, h.stamp, h.copy)
        with lock:
            if "/tx/" in key:
                sent.setdefault(ident, now)
            elif ident in sent:
                # Episodes alternate clean / latency in plan order: 3 clean, then 3 impaired.
                cond = "clean" if h.episode < 3 else "latency"
                delays[cond].append(now - sent.pop(ident))
                episode_condition[h.episode] = cond

    deadline = time.monotonic() + 30
    session = None
    while session is None and time.monotonic() < deadline:
        try:
            session = open_session(endpoints(None, [endpoint], mode="client"))
        except Exception:  # noqa: BLE001 - the router of `up` is not listening yet
            time.sleep(0.1)
    assert session is not None, "could not reach the router of agentcomm up"
    try:
        subs = [session.declare_subscriber(f"{keys.base}/tx/*", on_sample),
                session.declare_subscriber(f"{keys.base}/rx/*", on_sample)]
        out, err = up.communicate(timeout=120)
        for s in subs:
            s.undeclare()
    finally:
        session.close()
        if up.poll() is None:
            up.kill()
            up.communicate()
    assert up.returncode == 0, err
    json.loads(out)
    lat = np.array(delays["latency"]) * 1000.0
    clean = np.array(delays["clean"]) * 1000.0
    assert len(lat) > 300 and len(clean) > 300, (len(lat), len(clean))
    base = float(np.median(clean))  # the transport's own delay (two loopback hops)
    err_ms = lat - latency_ms
    p50, p99 = float(np.percentile(err_ms, 50)), float(np.percentile(err_ms, 99))
    print(f"one-way delay through the proxy at --latency-ms {latency_ms:g}: "
          f"p50 error {p50:+.1f} ms, p99 error {p99:+.1f} ms (clean transport p50 {base:.1f} ms,"
          f" {len(lat)} copies)")
    # The median is what the setting controls; the tail is the scheduling noise of a shared
    # 2-core machine, so it is only checked for gross errors (e.g. a delay applied twice).
    assert abs(p50) < 20.0
    assert p99 < 250.0


def test_realtime_with_every_dimension_runs(no_orphans) -> None:
    """Every impairment at once under the realtime clock (timers, stale repeats, conflicting
    evidence, truncation): the run completes and the load equals lockstep's (the same copies
    are sent; only their timing is real)."""
    from net_helpers import agentcomm_up

    flags = ["--latency-ms", "60", "--loss", "0.2", "--bandwidth", "0.5", "--async-steps", "1",
             "--stale-steps", "2", "--conflict", "0.1"]
    _, doc, _ = agentcomm_up("--task", "cp", "--task", "search", "--method", "resilient",
                             *flags, "--episodes", "2", "--concurrency", "4",
                             "--clock", "realtime", "--no-record")
    ref = run_bench(BenchSettings(tasks=("cp", "search"), methods=("resilient",),
                                  channel=ChannelSettings(latency_ms=60.0, loss=0.2,
                                                          bandwidth=0.5, async_steps=1,
                                                          stale_steps=2, conflict=0.1),
                                  episodes=2))
    assert len(doc["episodes"]) == len(ref.episodes) == 8
    for got, want in zip(doc["episodes"], ref.episodes, strict=True):
        assert got["condition"] == want.condition and got["seed"] == want.seed
        assert got["messages_per_step"] == want.messages_per_step
        assert got["payload_bits_per_step"] == want.payload_bits_per_step
        assert 0.0 <= got["performance"] <= 100.0
