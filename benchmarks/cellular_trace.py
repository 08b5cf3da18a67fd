"""A synthetic Mahimahi trace with the shape of a measured LTE downlink, and its figure.

No real cellular trace ships with agentcomm (the published Mahimahi traces are not ours to
redistribute), so the docs use this one.  Its shape follows what LTE traces show: a capacity
that wanders by an order of magnitude over fractions of a second (log-normal fading with a
time constant of ~0.5 s), short deep fades, and outages of 0.3-1.5 s (handovers) about every
15 s; opportunities arrive as a Poisson process at the momentary rate.  Every draw is a
counter-based draw from ``--seed``, so the file is the same on every host.

    python benchmarks/cellular_trace.py --out docs/traces/synthetic-lte.down \
        --figure docs/figures/synthetic-lte.png

Prints the trace's mean rate, its 10th/50th/90th percentile rate over 40 ms steps and the
share of steps with no capacity.  Then try it:

    agentcomm bench --task nav --method all --trace-down docs/traces/synthetic-lte.down
"""

from __future__ import annotations

import argparse
import math
from pathlib import Path

import numpy as np

from agentcomm.channel.delay import ar1, standard_normals
from agentcomm.channel.trace import OPPORTUNITY_BYTES, opportunities_per_step, parse_trace
from agentcomm.draws import purpose, uniform

P_FADE = purpose("synthetic-trace-fading")
P_OUTAGE = purpose("synthetic-trace-outage")
P_ARRIVAL = purpose("synthetic-trace-arrivals")


def rate_bps(seed: int, seconds: float, mean_mbps: float, tick_ms: int = 20) -> np.ndarray:
    """Momentary capacity per tick: log-normal AR(1) fading times outages."""
    n = int(seconds * 1000 / tick_ms)
    eps = standard_normals(np.uint64(seed), P_FADE, np.uint64(0),
                           np.arange(n, dtype=np.uint64)[:, None], np.uint64(0))
    rho = math.exp(-tick_ms / 500.0)                   # ~0.5 s time constant
    z = ar1(eps[None], rho)[0, :, 0]
    sigma = 0.9
    rate = mean_mbps * 1e6 * np.exp(sigma * z - sigma * sigma / 2)   # mean preserved
    # outages: a Poisson process of rate 1/15 s, each 0.3-1.5 s of nothing
    u = uniform(np.uint64(seed), P_OUTAGE, np.arange(n, dtype=np.uint64), np.uint64(0))
    starts = np.flatnonzero(u < tick_ms / 15000.0)
    length = uniform(np.uint64(seed), P_OUTAGE, starts.astype(np.uint64), np.uint64(1))
    for s, f in zip(starts, length, strict=True):
        rate[s: s + int((0.3 + 1.2 * f) * 1000 / tick_ms)] = 0.0
    return rate


def opportunities(seed: int, rate: np.ndarray, tick_ms: int = 20) -> list[int]:
    """Millisecond timestamps: Poisson arrivals of 1500-byte opportunities at the rate."""
    per_ms = np.repeat(rate, tick_ms) / (OPPORTUNITY_BYTES * 8) / 1000.0   # mean per ms
    u = uniform(np.uint64(seed), P_ARRIVAL, np.arange(per_ms.size, dtype=np.uint64))
    # inverse-CDF Poisson per millisecond (means are small: a few per ms at most)
    k = np.zeros(per_ms.size, dtype=np.int64)
    p = np.exp(-per_ms)
    cdf = p.copy()
    for i in range(1, 40):
        more = u >= cdf
        if not more.any():
            break
        k += more
        p = p * per_ms / i
        cdf = cdf + p
    stamps = np.repeat(np.arange(1, per_ms.size + 1), k)
    return stamps.tolist() or [per_ms.size]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=Path("synthetic-lte.down"))
    ap.add_argument("--figure", type=Path, default=None)
    ap.add_argument("--seconds", type=float, default=30.0)
    ap.add_argument("--mean-mbps", type=float, default=8.0)
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--step-ms", type=float, default=40.0)
    args = ap.parse_args()
    rate = rate_bps(args.seed, args.seconds, args.mean_mbps)
    stamps = opportunities(args.seed, rate)
    if stamps[-1] != int(args.seconds * 1000):
        stamps.append(int(args.seconds * 1000))   # the period is the trace's length
    text = "\n".join(map(str, stamps)) + "\n"
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(text)
    ts = parse_trace(text)
    steps = int(args.seconds * 1000 / args.step_ms)
    per_step = opportunities_per_step(ts, steps, args.step_ms) * OPPORTUNITY_BYTES * 8 / (
        args.step_ms / 1000.0) / 1e6
    q10, q50, q90 = np.percentile(per_step, [10, 50, 90])
    print(f"wrote {args.out}: {len(ts)} opportunities over {ts[-1] / 1000:.1f} s, mean "
          f"{len(ts) * OPPORTUNITY_BYTES * 8 / (ts[-1] / 1000) / 1e6:.2f} Mbit/s; per "
          f"{args.step_ms:g} ms step p10/p50/p90 {q10:.2f}/{q50:.2f}/{q90:.2f} Mbit/s, "
          f"{(per_step == 0).mean():.1%} of steps without capacity")
    if args.figure:
        import matplotlib
        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
        fig, ax = plt.subplots(figsize=(9, 3))
        t = np.arange(steps) * args.step_ms / 1000.0
        ax.step(t, per_step, where="post", lw=0.8)
        full = 1638 * 8 * 4 / (args.step_ms / 1000.0) / 1e6
        ax.axhline(full / 4, color="tab:red", lw=0.8, ls="--",
                   label="one full-precision copy per step")
        ax.set_xlabel("time (s)")
        ax.set_ylabel(f"capacity per {args.step_ms:g} ms step (Mbit/s)")
        ax.set_title("synthetic LTE downlink (Mahimahi format)")
        ax.legend(loc="upper right", fontsize=8)
        fig.tight_layout()
        args.figure.parent.mkdir(parents=True, exist_ok=True)
        fig.savefig(args.figure, dpi=120)
        print(f"wrote {args.figure}")


if __name__ == "__main__":
    main()
