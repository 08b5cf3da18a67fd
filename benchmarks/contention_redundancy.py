"""Where does redundancy stop paying under shared-medium contention? (issue 14, docs/beyond.md)

NAV and SEARCH, ResilientComm with redundancy k = 1..8 (k copies of every message per link and
step) and Full-Comm, without contention and under slotted ALOHA and non-persistent CSMA
(--slots 8, --csma-a 0.01), at 0 / 20 / 50 % loss; 30 episodes (seeds 42..71).  Prints the
table and draws OUT (default docs/figures/contention_redundancy.png).  Not a test::

    .venv/bin/python benchmarks/contention_redundancy.py [--episodes 30] [--slots 8]
"""

from __future__ import annotations

import argparse
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from agentcomm.bench.runner import run_batch  # noqa: E402
from agentcomm.methods import make_method  # noqa: E402
from agentcomm.settings import ChannelSettings  # noqa: E402
from agentcomm.tasks import make_task  # noqa: E402

KS = range(1, 9)
LOSSES = (0.0, 0.2, 0.5)
MACS = (None, "aloha", "csma")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--episodes", type=int, default=30)
    ap.add_argument("--slots", type=int, default=8)
    ap.add_argument("--out", type=Path, default=Path("docs/figures/contention_redundancy.png"))
    args = ap.parse_args()
    seeds = np.arange(42, 42 + args.episodes)
    fig, axes = plt.subplots(2, 3, figsize=(12, 6.5), sharey="row")
    for r, task_name in enumerate(("nav", "search")):
        task = make_task(task_name)
        for c, mac in enumerate(MACS):
            ax = axes[r][c]
            for loss, colour in zip(LOSSES, ("#0072B2", "#E69F00", "#D55E00"), strict=True):
                ch = ChannelSettings(loss=loss, contention=mac,
                                     slots=args.slots if mac else 8)
                chs = [ch] * len(seeds)
                perf = [run_batch(task, make_method("resilient", redundancy=k), chs,
                                  seeds).scores["performance"].mean() for k in KS]
                full = run_batch(task, make_method("full"), chs, seeds).scores[
                    "performance"].mean()
                best = int(np.argmax(perf)) + 1
                print(f"{task_name:6s} {mac or 'none':5s} loss {loss:.1f}: full {full:5.1f} "
                      "resilient k=1..8 " + " ".join(f"{p:5.1f}" for p in perf)
                      + f"  best k={best}")
                ax.plot(list(KS), perf, marker="o", color=colour, label=f"loss {loss:.0%}")
                ax.axhline(full, color=colour, linestyle=":", linewidth=1)
            ax.set_title(f"{task_name.upper()}: " + (f"{mac.upper()}, {args.slots} slots/step"
                                                      if mac else "no contention"), fontsize=10)
            ax.set_xlabel("redundancy k (copies per link and step)")
            if c == 0:
                ax.set_ylabel("performance (%)")
            ax.grid(alpha=0.3)
    axes[0][0].legend(fontsize=8, title="ResilientComm (dotted: Full-Comm)", title_fontsize=8)
    fig.suptitle(f"Redundancy under shared-medium contention ({args.episodes} episodes per "
                 "point)", fontsize=11)
    fig.tight_layout()
    args.out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(args.out, dpi=110)
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
