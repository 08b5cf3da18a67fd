"""AURC of AdaptiveComm against Full-Comm and ResilientComm (issue 14, docs/beyond.md).

Sweeps: packet loss (D2) alone, packet loss under the bit budget of SPEC.md §3 at 1x and 2x
(the bandwidth-normalized table's two budgets, swept over all 11 loss levels), and, for the
record, bandwidth collapse (D3) and the other four dimensions.  30 episodes per condition,
seeds 42.., every task.  Prints AURC (% of P(0)) per task, sweep and method, and the margin of
adaptive over the better of the two.  Not a test: nothing is asserted::

    .venv/bin/python benchmarks/adaptive_aurc.py [--episodes 30] [--all-dims]
"""

from __future__ import annotations

import argparse
import time
from collections import defaultdict

from agentcomm.bench.conditions import ALL_DIMENSIONS, BenchSettings
from agentcomm.bench.sweep import run_bench
from agentcomm.metrics import aurc
from agentcomm.settings import ChannelSettings

METHODS = ("full", "resilient", "adaptive")


def curves(settings: BenchSettings) -> dict[tuple[str, str, str], tuple]:
    """(task, method, dim) -> (P(0), P(max), AURC, mean performance over the sweep, messages
    per step and payload bits per step at level 0)."""
    res = run_bench(settings)
    by = defaultdict(list)
    for s in res.summary:
        if s.level is not None:
            by[(s.task, s.method, s.impairment)].append(s)
    out = {}
    for key, rows in by.items():
        rows.sort(key=lambda r: r.level)
        sev = [r.severity / rows[-1].severity for r in rows]
        out[key] = (rows[0].mean, rows[-1].mean,
                    aurc([r.severity for r in rows], [r.mean for r in rows]),
                    # the same trapezoid, not divided by P(0): absolute mean performance
                    sum((a.mean + b.mean) / 2 * (sb - sa) for a, b, sa, sb in
                        zip(rows, rows[1:], sev, sev[1:], strict=False)),
                    rows[0].messages_per_step, rows[0].payload_bits_per_step)
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--episodes", type=int, default=30)
    ap.add_argument("--all-dims", action="store_true", help="also the five other dimensions")
    args = ap.parse_args()
    tasks = ("cp", "nav", "search")
    runs = [("loss", ChannelSettings()), ("loss @ budget 1x", ChannelSettings(budget=1.0)),
            ("loss @ budget 2x", ChannelSettings(budget=2.0))]
    started = time.perf_counter()
    table = []
    for label, ch in runs:
        c = curves(BenchSettings(tasks=tasks, methods=METHODS, sweep=("loss",), channel=ch,
                                 episodes=args.episodes))
        table += [(label, t, c) for t in tasks]
    if args.all_dims:
        others = tuple(d for d in ALL_DIMENSIONS if d != "loss")
        c = curves(BenchSettings(tasks=tasks, methods=METHODS, sweep=others,
                                 episodes=args.episodes))
        table += [(d, t, c) for d in others for t in tasks]
    print(f"{'sweep':18s} {'task':6s} " + " ".join(f"{m:>29s}" for m in METHODS)
          + "   adaptive - best other: AURC, mean perf.")
    loads = {}
    for label, t, c in table:
        dim = label.split(" ")[0]
        cells, areas, means = [], {}, {}
        for m in METHODS:
            p0, pmax, a, mean, msgs, bits = c[(t, m, dim)]
            areas[m], means[m] = a, mean
            loads[(label if "budget" in label else "no budget", t, m)] = (msgs, bits)
            cells.append(f"{a:6.1f} {mean:5.1f} ({p0:5.1f}->{pmax:5.1f})")
        margin = areas["adaptive"] - max(areas["full"], areas["resilient"])
        gain = means["adaptive"] - max(means["full"], means["resilient"])
        print(f"{label:18s} {t:6s} " + " ".join(f"{x:>29s}" for x in cells)
              + f"   {margin:+5.1f} {gain:+5.1f}")
    print("cells: AURC (% of own P(0)), mean performance over the sweep (absolute %), "
          "(P(0) -> P(max))")
    print("\nload at level 0: messages/step, payload bits/step (all links)")
    for (label, t, m), (msgs, bits) in loads.items():
        print(f"  {label:18s} {t:6s} {m:10s} {msgs:6.1f} {bits:10,.0f}")
    print(f"{time.perf_counter() - started:.1f} s")


if __name__ == "__main__":
    main()
