"""The realtime proxy's own delay: one-way tx -> rx delay of every copy at ``--latency-ms``
beside the clean channel's (the transport's two loopback hops plus the proxy's handling),
measured by an independent Zenoh subscriber in the same run (issue 11, "delays held to the
physical limit").  Also prints the run's timing-fidelity verdict.

    .venv/bin/python benchmarks/realtime_delay.py                    # NAV, 100 ms, 3+3 episodes
    .venv/bin/python benchmarks/realtime_delay.py --latency-ms 40 --episodes 6

Not a test: figures depend on the machine (2 cores shared here).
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

from agentcomm.protocol.framing import is_frame, unpack_frame
from agentcomm.transport.keys import Keys, new_run_id
from agentcomm.transport.session import endpoints, free_port, open_session
from agentcomm.wire import Header, Kind


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--task", default="nav")
    ap.add_argument("--latency-ms", type=float, default=100.0)
    ap.add_argument("--episodes", type=int, default=3, help="per condition (clean, latency)")
    args = ap.parse_args(argv)
    run, endpoint = new_run_id(), f"tcp/127.0.0.1:{free_port()}"
    n = args.episodes
    up = subprocess.Popen(
        [sys.executable, "-m", "agentcomm.cli", "up", "--task", args.task, "--method", "full",
         "--latency-ms", str(args.latency_ms), "--episodes", str(n), "--concurrency",
         str(2 * n), "--clock", "realtime", "--run", run, "--listen", endpoint, "--json",
         "--no-record"], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
        env={**os.environ, "COLUMNS": "200"})
    sent: dict[tuple, float] = {}
    delays: dict[str, list[float]] = {"clean": [], "latency": []}
    lock = threading.Lock()
    keys = Keys(run)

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
                elif ident in sent:  # plan order: n clean episodes, then n impaired
                    delays["clean" if h.episode < n else "latency"].append(now - sent.pop(ident))

    session, deadline = None, time.monotonic() + 30
    while session is None and time.monotonic() < deadline:
        try:
            session = open_session(endpoints(None, [endpoint], mode="client"))
        except Exception:  # noqa: BLE001 - the router of `up` is not listening yet
            time.sleep(0.1)
    if session is None:
        raise SystemExit("could not reach the router of agentcomm up")
    try:
        subs = [session.declare_subscriber(f"{keys.base}/tx/*", on_sample),
                session.declare_subscriber(f"{keys.base}/rx/*", on_sample)]
        out, err = up.communicate(timeout=300)
        for s in subs:
            s.undeclare()
    finally:
        session.close()
    if up.returncode != 0:
        raise SystemExit(f"up failed: {err[-2000:]}")
    doc = json.loads(out)
    clean = np.array(delays["clean"]) * 1000.0
    lat = np.array(delays["latency"]) * 1000.0 - args.latency_ms
    for name, d in (("clean (transport + proxy)", clean),
                    (f"--latency-ms {args.latency_ms:g}, minus the setting", lat)):
        print(f"{name:45} p50 {np.percentile(d, 50):+6.2f} ms  p90 {np.percentile(d, 90):+6.2f} "
              f"ms  p99 {np.percentile(d, 99):+6.2f} ms  ({d.size} copies, "
              f"{np.mean(d > 10.0):.1%} over +10 ms)")
    extra = lat - np.median(clean)
    print(f"{'added beyond emulated and clean transport':45} p50 {np.percentile(extra, 50):+6.2f}"
          f" ms  p99 {np.percentile(extra, 99):+6.2f} ms")
    f = doc["fidelity"]
    print(f"timing: fidelity_ok {doc['fidelity_ok']}, {f['flagged_episodes']} of {f['episodes']} "
          f"episodes flagged, max lateness {f['max_lateness_ms']:.1f} ms; load average "
          f"{os.getloadavg()[0]:.1f}")


if __name__ == "__main__":
    main()
