"""Realtime clock against the wall clock: delay through the proxy, and scores against lockstep.

    .venv/bin/python benchmarks/realtime_latency.py                  # both parts
    .venv/bin/python benchmarks/realtime_latency.py --part delay --latency-ms 100
    .venv/bin/python benchmarks/realtime_latency.py --part agreement --episodes 12

Part 1 (delay): ``agentcomm up --clock realtime --latency-ms L`` on NAV; an independent Zenoh
subscriber sees every copy on ``tx/*`` and again on ``rx/*`` and prints the one-way delay
error against L (p50, p99), and the clean transport's own delay (two loopback hops).

Part 2 (agreement): NAV under D4 async (in steps) through realtime and through the in-process
bench; prints both means with their 95 % CIs and whether they overlap.

These were assertions in tests/net/test_net_realtime.py (|p50| < 20 ms, p99 < 250 ms, means
within the CIs); they depend on how loaded the host is, so they are figures here.  That the
realtime schedule applies the same rules as lockstep is tested in virtual time
(tests/test_protocol_realtime.py).
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import threading
import time

import numpy as np

from agentcomm.bench.conditions import BenchSettings
from agentcomm.bench.sweep import run_bench
from agentcomm.protocol.framing import is_frame, unpack_frame
from agentcomm.settings import ChannelSettings
from agentcomm.transport.keys import Keys, new_run_id
from agentcomm.transport.session import endpoints, free_port, open_session
from agentcomm.wire import Header, Kind

UP = [sys.executable, "-m", "agentcomm.cli", "up"]


def delay(latency_ms: float, episodes: int) -> None:
    run, endpoint = new_run_id(), f"tcp/127.0.0.1:{free_port()}"
    up = subprocess.Popen(
        UP + ["--task", "nav", "--method", "full", "--latency-ms", str(latency_ms),
              "--episodes", str(episodes), "--concurrency", str(episodes), "--clock",
              "realtime", "--run", run, "--listen", endpoint, "--json", "--no-record"],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
        env={**os.environ, "COLUMNS": "200"})
    sent: dict[tuple, float] = {}
    delays: dict[str, list[float]] = {"clean": [], "latency": []}
    lock = threading.Lock()

    def on_sample(sample) -> None:
        now = time.monotonic()
        raw = sample.payload.to_bytes()
        key = str(sample.key_expr)
        for msg in (unpack_frame(raw) if is_frame(raw) else [raw]):
            h = Header.unpack(msg)
            if h.kind is not Kind.DATA:
                continue
            ident = (h.episode, h.sender, h.receiver, h.stamp, h.copy)
            with lock:
                if "/tx/" in key:
                    sent.setdefault(ident, now)
                elif ident in sent:  # plan order: the clean episodes, then the impaired
                    cond = "clean" if h.episode < episodes else "latency"
                    delays[cond].append(now - sent.pop(ident))

    deadline = time.monotonic() + 30
    session = None
    while session is None and time.monotonic() < deadline:
        try:
            session = open_session(endpoints(None, [endpoint], mode="client"))
        except Exception:  # noqa: BLE001 - the router of `up` is not listening yet
            time.sleep(0.1)
    if session is None:
        sys.exit("could not reach the router of agentcomm up")
    base = Keys(run).base
    try:
        subs = [session.declare_subscriber(f"{base}/tx/*", on_sample),
                session.declare_subscriber(f"{base}/rx/*", on_sample)]
        _, err = up.communicate(timeout=300)
        for s in subs:
            s.undeclare()
    finally:
        session.close()
        if up.poll() is None:
            up.kill()
            up.communicate()
    if up.returncode != 0:
        sys.exit(f"agentcomm up failed: {err[-2000:]}")
    lat = np.array(delays["latency"]) * 1000.0
    clean = np.array(delays["clean"]) * 1000.0
    e = lat - latency_ms
    print(f"one-way delay through the proxy at --latency-ms {latency_ms:g}: p50 error "
          f"{np.percentile(e, 50):+.1f} ms, p99 error {np.percentile(e, 99):+.1f} ms "
          f"(clean transport p50 {np.median(clean):.1f} ms; {len(lat)} copies)")


def agreement(episodes: int) -> None:
    proc = subprocess.run(
        UP + ["--task", "nav", "--method", "full", "--async-steps", "2", "--episodes",
              str(episodes), "--concurrency", "6", "--clock", "realtime", "--no-record",
              "--json"], capture_output=True, text=True, timeout=600)
    if proc.returncode != 0:
        sys.exit(f"agentcomm up failed: {proc.stderr[-2000:]}")
    doc = json.loads(proc.stdout)
    ref = run_bench(BenchSettings(tasks=("nav",), methods=("full",),
                                  channel=ChannelSettings(async_steps=2), episodes=episodes))
    for rt, ls in zip(doc["summary"], ref.summary, strict=True):
        gap = abs(rt["mean"] - ls.mean)
        print(f"{rt['condition']}: realtime {rt['mean']:.1f} ± {rt['ci95']:.1f}, lockstep "
              f"{ls.mean:.1f} ± {ls.ci95:.1f}, gap {gap:.1f} "
              f"({'within' if gap <= rt['ci95'] + ls.ci95 else 'OUTSIDE'} the CIs)")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--part", choices=("delay", "agreement", "both"), default="both")
    ap.add_argument("--latency-ms", type=float, default=100.0)
    ap.add_argument("--episodes", type=int, default=3)
    a = ap.parse_args()
    if a.part in ("delay", "both"):
        delay(a.latency_ms, a.episodes)
    if a.part in ("agreement", "both"):
        agreement(max(a.episodes, 12))


if __name__ == "__main__":
    main()
