"""Throughput of the contention models against their textbook curves (issue 14).

Slotted ALOHA (S = G e^-G) and non-persistent CSMA (Kleinrock & Tobagi 1975, a = 0.01 and
0.1), measured through agentcomm.channel.contention.collisions with 2 000 slots per step and
n = G x 2 000 copies, 20 steps per point.  Draws OUT (docs/figures/contention_throughput.png)::

    .venv/bin/python benchmarks/contention_throughput.py
"""

from __future__ import annotations

import argparse
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from agentcomm.channel.contention import (  # noqa: E402
    MACS,
    aloha_throughput,
    collisions,
    csma_throughput,
)
from agentcomm.channel.rules import link_key  # noqa: E402

SLOTS, STEPS = 2000, 20


def measured(mac: str, g: float, a: float = 0.01) -> float:
    n = max(1, int(round(g * SLOTS)))
    links = link_key(np.zeros(n, np.int64), np.arange(n))
    contend = np.ones((1, n, 1), bool)
    ok = [n - collisions(np.array([7]), links, t, contend, np.array([MACS[mac]]),
                         np.array([SLOTS]), np.array([a])).sum() for t in range(STEPS)]
    return float(np.mean(ok)) / SLOTS


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--out", type=Path, default=Path("docs/figures/contention_throughput.png"))
    args = ap.parse_args()
    g = np.logspace(-2, np.log10(50), 200)
    pts = np.array([0.05, 0.1, 0.25, 0.5, 1, 2, 4, 8, 16, 32])
    fig, ax = plt.subplots(figsize=(7, 4.2))
    ax.plot(g, aloha_throughput(g), color="#0072B2", label="slotted ALOHA: G e^-G")
    ax.plot(pts[pts <= 8], [measured("aloha", x) for x in pts[pts <= 8]], "o",
            color="#0072B2", label="slotted ALOHA, measured")
    for a, colour in ((0.01, "#D55E00"), (0.1, "#009E73")):
        ax.plot(g, csma_throughput(g, a), color=colour,
                label=f"non-persistent CSMA a={a} (Kleinrock & Tobagi 1975)")
        ax.plot(pts, [measured("csma", x, a) for x in pts], "s", color=colour,
                label=f"CSMA a={a}, measured")
    ax.axhline(1 / np.e, color="#0072B2", linestyle=":", linewidth=1)
    ax.set_xscale("log")
    ax.set_xlabel("offered load G (copies per packet time)")
    ax.set_ylabel("throughput S (successes per packet time)")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7)
    ax.set_title(f"Contention models against their curves ({SLOTS} slots, {STEPS} steps/point)",
                 fontsize=10)
    fig.tight_layout()
    args.out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(args.out, dpi=110)
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
