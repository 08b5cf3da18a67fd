"""``agentcomm analyze BRIDGE.mcap --plot``: the timeline of a bridge recording.

Top: one row per (direction, key), one tick per sample at its arrival at the bridge, coloured
by what the bridge did (delivered at once, delivered after a delay, dropped by loss, by a full
queue, blocked, unsent at stop); drops are drawn over deliveries so a loss burst shows as a red
band.  Middle: the measured delay of every delivered sample (arrival to the put on the other
side).  Bottom: its lateness, actual - intended forwarding time, against the fidelity monitor's
tolerance: points above the dashed line were delayed by the host, not by the channel.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from agentcomm.record.bridge import LATE_MS, UNSENT, timed_samples
from agentcomm.record.scene import COLOURS

#: Outcome -> colour (the benchmark timeline's where they mean the same), in drawing order.
OUTCOMES = {"delivered": COLOURS["delivered"][:3], "delayed": (0.1, 0.6, 0.75),
            UNSENT: (0.35, 0.35, 0.35), "blocked": (0.6, 0.6, 0.6),
            "queue": (0.95, 0.6, 0.1), "loss": COLOURS["dropped"][:3]}


def outcome(s: dict[str, Any]) -> str:
    d = s["decision"]
    if d == "delivered" and s["delay_ms"] > 0:
        return "delayed"
    return d if d in OUTCOMES else "loss"


def plot_bridge(path: str | Path, out_dir: str | Path, doc: dict[str, Any]) -> list[Path]:
    """Write ``timeline.png`` into ``out_dir``; ``doc`` is record.bridge.report's."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.lines import Line2D

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    rows = [(r["direction"], r["key"]) for r in doc["keys"]]
    index = {k: i for i, k in enumerate(rows)}
    t0 = doc["start_ns"]
    ticks: dict[str, tuple[list[float], list[int]]] = {o: ([], []) for o in OUTCOMES}
    delay: dict[int, tuple[list[float], list[float], list[float]]] = {
        i: ([], [], []) for i in range(len(rows))}
    for t, s in timed_samples(path):
        i = index[(s["direction"], s["key"])]
        x = (t - t0) / 1e9
        o = outcome(s)
        ticks[o][0].append(x)
        ticks[o][1].append(i)
        if "measured_ms" in s and s.get("measured_ms") is not None:
            delay[i][0].append(x)
            delay[i][1].append(s["measured_ms"])
            delay[i][2].append(s.get("lateness_ms", s["measured_ms"] - s["delay_ms"]))
    n = max(len(rows), 1)
    fig, (ax_k, ax_d, ax_l) = plt.subplots(
        3, 1, figsize=(11, 1.6 + 0.32 * n + 5.0), sharex=True, dpi=100,
        gridspec_kw={"height_ratios": [0.32 * n + 0.6, 2.4, 1.8]})
    for o, colour in OUTCOMES.items():
        xs, ys = ticks[o]
        if xs:
            ax_k.vlines(xs, [y - 0.38 for y in ys], [y + 0.38 for y in ys], colors=[colour],
                        lw=0.8)
    labels = []
    for r in doc["keys"]:
        drops = sum(r["dropped"].values())
        labels.append(f"{r['direction']} {r['key']}  ({r['sent']}, "
                      f"{100.0 * drops / r['sent']:.0f}% dropped)")
    ax_k.set_yticks(range(len(rows)), labels, fontsize=7)
    ax_k.set_ylim(n - 0.5, -0.5)
    used = [o for o in OUTCOMES if ticks[o][0]]
    ax_k.legend(handles=[Line2D([], [], color=OUTCOMES[o], lw=3, label=o) for o in used],
                ncol=len(used) or 1, fontsize=7, loc="lower left", bbox_to_anchor=(0, 1.0),
                frameon=False)
    ax_k.set_title(f"bridge recording {Path(path).name} · {doc['samples']:,} samples, "
                   f"{len(rows)} keys · seed {doc['seed']}", fontsize=9, pad=18)

    tab = plt.get_cmap("tab10")
    palette = [tab(i) for i in (0, 4, 1, 5, 6, 7, 8, 9)]  # no green or red: outcomes' colours

    def cmap(i: int):
        return palette[i % len(palette)]
    for i, (xs, ds, _) in delay.items():
        if xs:
            ax_d.scatter(xs, ds, s=4, color=cmap(i), lw=0,
                         label=f"{rows[i][0]} {rows[i][1]}")
    ax_d.set_ylabel("measured delay (ms)", fontsize=8)
    ax_d.set_ylim(bottom=0)
    ax_d.grid(alpha=0.3)
    if any(delay[i][0] for i in delay):
        ax_d.legend(fontsize=7, ncol=3, loc="upper left", markerscale=3)
    ax_d.set_title("delivered samples: arrival at the bridge to the put on the other side",
                   fontsize=8, loc="left")

    for i, (xs, _, lt) in delay.items():
        if xs:
            ax_l.scatter(xs, lt, s=4, color=cmap(i), lw=0)
    ax_l.axhline(LATE_MS, color=COLOURS["dropped"][:3], lw=0.9, ls="--",
                 label=f"late: more than {LATE_MS:g} ms after the intended time")
    fid = doc["fidelity"]
    ax_l.set_title(f"forwarding lateness (actual - intended): {fid['late']} of "
                   f"{fid['events']} late, max {fid['max_lateness_ms']:.1f} ms",
                   fontsize=8, loc="left")
    ax_l.set_ylabel("lateness (ms)", fontsize=8)
    ax_l.set_xlabel("time since the first sample (s)", fontsize=8)
    top = max([LATE_MS * 1.5] + [max(v[2]) * 1.1 for v in delay.values() if v[2]])
    ax_l.set_ylim(min([0.0] + [min(v[2]) for v in delay.values() if v[2]]), top)
    ax_l.grid(alpha=0.3)
    ax_l.legend(fontsize=7, loc="upper right")
    fig.tight_layout()
    target = out / "timeline.png"
    fig.savefig(target)
    plt.close(fig)
    return [target]
