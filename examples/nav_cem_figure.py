"""Robustness curves of bench runs side by side: one line per (policy, method), 95 % CI band.

    python examples/nav_cem_figure.py runs/nav-scripted runs/nav-trained -o docs/figures/x.png

Each argument is a ``bench --out`` directory of a sweep; its policy is read from settings.json.
"""

from __future__ import annotations

import argparse
import csv
import json
from collections import defaultdict
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402


def curves(run: Path) -> tuple[str, dict[tuple[str, str], list[tuple[float, float, float]]]]:
    """(policy, {(method, dimension): [(severity, mean, ci95), ...]}) of one bench run."""
    settings = json.loads((run / "settings.json").read_text())["settings"]
    policy = settings.get("policy", "scripted")
    out: dict[tuple[str, str], list] = defaultdict(list)
    with (run / "summary.csv").open() as f:
        for row in csv.DictReader(f):
            if row["level"] == "":
                continue
            out[(row["method"], row["impairment"])].append(
                (float(row["severity"]), float(row["mean"]), float(row["ci95"])))
    return policy, {k: sorted(v) for k, v in out.items()}


def plot(runs: list[Path], out: Path) -> Path:
    data = [curves(r) for r in runs]
    dims = sorted({dim for _, c in data for _, dim in c})
    fig, axes = plt.subplots(1, len(dims), figsize=(6 * len(dims), 4), squeeze=False)
    styles = ["-", "--", ":", "-."]
    for ax, dim in zip(axes[0], dims, strict=True):
        for i, (policy, c) in enumerate(data):
            for (method, d), pts in sorted(c.items()):
                if d != dim:
                    continue
                x, y, ci = (list(v) for v in zip(*pts, strict=True))
                line, = ax.plot(x, y, styles[i % len(styles)], marker="o", ms=3,
                                label=f"{policy}, {method}")
                ax.fill_between(x, [a - b for a, b in zip(y, ci, strict=True)],
                                [a + b for a, b in zip(y, ci, strict=True)],
                                color=line.get_color(), alpha=0.15)
        ax.set_xlabel(f"{dim} severity")
        ax.set_ylabel("NAV performance (% waypoints reached)")
        ax.set_ylim(0, 100)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
    fig.tight_layout()
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=110)
    plt.close(fig)
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("runs", nargs="+", type=Path)
    ap.add_argument("-o", "--out", type=Path, required=True)
    a = ap.parse_args(argv)
    print(plot(a.runs, a.out))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
