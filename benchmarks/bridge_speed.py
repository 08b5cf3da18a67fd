"""Throughput and added delay of ``agentcomm bridge`` against a direct connection, same run.

    python benchmarks/bridge_speed.py [--n 10000] [--size 1000] [--paced 400] [--latency-ms 20]

Three paths between a zenoh-python publisher and subscriber (separate processes, loopback
routers, multicast scouting off): *direct* (both on router A), *bridge* (A -> bridge -> B,
no impairment) and *bridge+latency* (the same with ``--latency-ms``).  For each: a paced stream
(one sample every 2 ms) gives the one-way delay (receive time minus send time, same host
clock) and a burst of ``--n`` samples of ``--size`` bytes gives the throughput.  Prints figures
and ratios; asserts nothing (wall-clock figures depend on the machine and its load).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests" / "support"))
from bridge_net import Procs  # noqa: E402


def one(path: str, n: int, size: int, interval_ms: float, latency_ms: float) -> dict:
    with Procs() as ps:
        a, b = ps.routers(2)
        dst = a if path == "direct" else b
        sub = ps.app("sub", dst, "data/**", "--token", "ready/sub", "--linger", "1.0",
                     "--timeout", "120", ready=False)
        br = None
        if path != "direct":
            extra = ["--impair", "data/**", "--latency-ms", str(latency_ms)] if (
                path == "bridge+latency") else []
            br = ps.bridge("--side-a", a, "--side-b", b, "--direction", "a-to-b", *extra)
        ps.wait_ready(sub)
        wait = ["--wait-token", "ready/sub"] if path == "direct" else []
        pub = ps.app("pub", a, "data/x", str(n), "--size", str(size), "--interval-ms",
                     str(interval_ms), "--timeout", "120", *wait, ready=False)
        ps.result(pub, timeout=300)
        got = ps.result(sub, timeout=300)["received"]
        if br is not None:
            ps.stop_bridge(br)
    rows = [r for r in got if r["key"] == "data/x"]
    if not rows:
        return {"received": 0}
    lat = np.array([(r["recv_ns"] - r["sent_ns"]) / 1e6 for r in rows])
    span = (max(r["recv_ns"] for r in rows) - min(r["sent_ns"] for r in rows)) / 1e9
    return {"received": len(rows), "p50_ms": float(np.median(lat)),
            "p95_ms": float(np.percentile(lat, 95)), "per_s": len(rows) / span,
            "mbit_s": len(rows) * size * 8 / span / 1e6}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=10000)
    ap.add_argument("--size", type=int, default=1000)
    ap.add_argument("--paced", type=int, default=400)
    ap.add_argument("--latency-ms", type=float, default=20.0)
    a = ap.parse_args()
    paths = ("direct", "bridge", "bridge+latency")
    print(f"{'path':16} {'paced p50 ms':>13} {'paced p95 ms':>13} {'burst /s':>10} "
          f"{'Mbit/s':>8} {'received':>9}")
    res = {}
    for path in paths:
        paced = one(path, a.paced, 64, 2.0, a.latency_ms)
        burst = one(path, a.n, a.size, 0.0, a.latency_ms)
        res[path] = (paced, burst)
        print(f"{path:16} {paced.get('p50_ms', float('nan')):13.2f} "
              f"{paced.get('p95_ms', float('nan')):13.2f} {burst.get('per_s', 0):10.0f} "
              f"{burst.get('mbit_s', 0):8.1f} {paced['received']:>4}/{a.paced} "
              f"{burst['received']:>5}/{a.n}")
    d, b, bl = (res[p] for p in paths)
    print(f"added delay of the bridge (p50): {b[0]['p50_ms'] - d[0]['p50_ms']:.2f} ms; "
          f"with --latency-ms {a.latency_ms:g}: {bl[0]['p50_ms'] - d[0]['p50_ms']:.2f} ms "
          f"(configured + bridge: {a.latency_ms + b[0]['p50_ms'] - d[0]['p50_ms']:.2f} ms)")
    print(f"throughput ratio bridge/direct: {b[1]['per_s'] / d[1]['per_s']:.2f}")


if __name__ == "__main__":
    main()
