"""``agentcomm analyze FILE --plot``: a timeline picture per episode.

Top: one row per link, one cell per step, coloured by what the channel did (delivered, late
= delivered after a delay, truncated, dropped, in flight, stale, corrupted; blank: idle).
Middle: each agent's progress (goals reached; CP: the team's correct and false detections).
Bottom: the failure tags as spans, one row per agent (and the team), labelled by kind.
Next to it, the scene at the step where the first tag starts (``agentcomm.record.scene``).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from agentcomm.record import schemas as S
from agentcomm.record.reader import Episode, Recording
from agentcomm.record.scene import COLOURS, agent_colour, recorded_frames, save_png

#: Timeline colours: the scene's, plus "late" (delivered after a delay).
LANES = {**COLOURS, "late": (0.1, 0.6, 0.75, 1.0)}
ORDER = ("delivered", "late", "truncated", "in-flight", "dropped", "stale", "corrupted")
TAG_COLOURS = {"waypoint_loss": (0.9, 0.3, 0.2), "stale_chase": (0.55, 0.35, 0.85),
               "graceful_isolation": (0.3, 0.6, 0.9), "detection_hallucination": (1.0, 0.1, 0.8),
               "coverage_collapse": (0.95, 0.6, 0.1)}


def link_timeline(ep: Episode) -> dict[str, dict[int, str]]:
    """link name -> step -> outcome (as the scene colours it, with delivered-late apart)."""
    from agentcomm.record.scene import recorded_outcomes

    out: dict[str, dict[int, str]] = {}
    per = recorded_outcomes(ep.tx, ep.rx)
    late = {(x["step"], x["sender"], x["receiver"]) for x in ep.rx
            if x["event"] == "delivered" and x.get("age", 0) > 0}
    for t, links in per.items():
        for (s, r), o in links.items():
            if o == "delivered" and (t, s, r) in late:
                o = "late"
            out.setdefault(S.link_name(s, r), {})[t] = o
    return out


def plot_episode(rec: Recording, eid: int, tags: list[Any], path: str | Path) -> Path:
    """The timeline PNG of one episode; ``tags`` are analyze's tags of that episode."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.patches import Patch, Rectangle

    ep = rec.episodes[eid]
    lanes = link_timeline(ep)
    names = sorted(lanes, key=_link_key) or [S.link_name(s, r) for s, r, *_ in (
        (x["sender"], x["receiver"]) for x in (ep.start or {}).get("links", []))]
    n_steps = int((ep.start or {}).get("n_steps") or 1 + max(
        (x["step"] for x in ep.truth + ep.tx), default=0))
    who = sorted({t.agent for t in tags})
    fig, (ax_l, ax_p, ax_t) = plt.subplots(
        3, 1, figsize=(11, 2.2 + 0.28 * len(names) + 0.3 * max(len(who), 1) + 2.2),
        sharex=True, gridspec_kw={"height_ratios": [max(len(names), 1) * 0.28 + 0.4, 2.2,
                                                    max(len(who), 1) * 0.3 + 0.4]}, dpi=100)
    for i, name in enumerate(names):
        for t, o in lanes.get(name, {}).items():
            if o == "idle":
                continue
            ax_l.add_patch(Rectangle((t - 0.5, i - 0.4), 1.0, 0.8, color=LANES[o][:3], lw=0))
    ax_l.set_yticks(range(len(names)), names, fontsize=7)
    ax_l.set_ylim(len(names) - 0.5, -0.5)
    ax_l.legend(handles=[Patch(color=LANES[o][:3], label=o) for o in ORDER], ncol=len(ORDER),
                fontsize=7, loc="lower left", bbox_to_anchor=(0, 1.0), frameon=False)
    st = ep.start or {}
    ax_l.set_title(f"episode {eid} · {(st.get('task') or {}).get('name', '?')} / "
                   f"{(st.get('method') or {}).get('name', '?')} · seed {st.get('seed')}"
                   + _condition(st), fontsize=9, pad=18)

    truth = sorted(ep.truth, key=lambda r: r["step"])
    if truth and "progress" in truth[0]:
        for k in range(len(truth[0]["progress"])):
            ax_p.step([r["step"] for r in truth], [r["progress"][k] for r in truth],
                      where="post", color=_on_white(agent_colour(k)), lw=1.8,
                      label=f"agent {k}")
        ax_p.set_ylabel("goals reached", fontsize=8)
    elif truth and "objects" in truth[0]:
        tp = [len(set(r.get("team", [])) & set(r["objects"])) for r in truth]
        fp = [len(set(r.get("team", [])) - set(r["objects"])) for r in truth]
        steps = [r["step"] for r in truth]
        ax_p.plot(steps, tp, color=COLOURS["delivered"][:3], lw=1.8, label="team: correct")
        ax_p.plot(steps, fp, color=COLOURS["dropped"][:3], lw=1.8, label="team: false")
        ax_p.axhline(len(set(truth[0]["objects"])), color="grey", lw=0.8, ls="--",
                     label="objects")
        ax_p.set_ylabel("cells", fontsize=8)
    ax_p.legend(fontsize=7, ncol=6, loc="upper left")
    ax_p.grid(alpha=0.3)

    rows = {a: i for i, a in enumerate(who)}
    for t in tags:
        c = TAG_COLOURS.get(t.kind, (0.5, 0.5, 0.5))
        y = rows[t.agent]
        ax_t.add_patch(Rectangle((t.first_step - 0.5, y - 0.35), t.last_step - t.first_step + 1,
                                 0.7, color=c, alpha=0.85, lw=0))
        ax_t.text(t.first_step - 0.3, y, t.kind.replace("_", " "), fontsize=6, va="center",
                  color="white", clip_on=True)
        ax_p.axvspan(t.first_step - 0.5, t.last_step + 0.5, color=c, alpha=0.08, lw=0)
    ax_t.set_yticks(range(len(who)), ["team" if a < 0 else f"agent {a}" for a in who],
                    fontsize=7)
    ax_t.set_ylim(max(len(who), 1) - 0.5, -0.5)
    if not tags:
        ax_t.text(n_steps / 2, 0, "no failure tags", ha="center", va="center", fontsize=8,
                  color="grey")
        ax_t.set_yticks([])
    ax_t.set_xlabel("step", fontsize=8)
    ax_t.set_xlim(-0.5, n_steps - 0.5)
    ax_t.set_title("failure tags (analyze)", fontsize=8, loc="left")
    end = (ep.end or {}).get("scores", {})
    if "performance" in end:
        ax_p.set_title(f"performance {end['performance']:.1f}", fontsize=8, loc="right")
    fig.tight_layout()
    out = Path(path)
    fig.savefig(out)
    plt.close(fig)
    return out


def _on_white(c: tuple[float, ...]) -> tuple[float, ...]:
    """The agent's colour (chosen for the dark scene) darkened enough to read on white."""
    lum = 0.3 * c[0] + 0.59 * c[1] + 0.11 * c[2]
    return tuple(v * 0.55 for v in c[:3]) if lum > 0.7 else tuple(c[:3])


def _condition(start: dict[str, Any]) -> str:
    from agentcomm.settings import ChannelSettings

    ch = start.get("channel")
    return f" · {ChannelSettings.from_dict(ch).label()}" if isinstance(ch, dict) else ""


def _link_key(name: str) -> tuple:
    def key(node: str):
        return (0, int(node[5:]), "") if node.startswith("agent") and node[5:].isdigit() \
            else (1, 0, node)
    s, _, r = name.partition(":")
    return key(s) + key(r)


def plot_dir(path: str | Path) -> Path:
    """Where ``--plot`` writes by default: ``FILE.plots/`` next to the recording."""
    p = Path(path)
    stem = p.name[: -len(".mcap")] if p.name.endswith(".mcap") else p.name
    return p.with_name(stem + ".plots")


def plot_all(rec: Recording, tags: list[Any], out_dir: str | Path,
             episodes: set[int] | None = None) -> list[Path]:
    """A timeline PNG and a scene PNG (at the first tag's step, else mid-episode) per
    episode."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    written = []
    wire = None
    for eid, ep in rec.episodes.items():
        if episodes is not None and eid not in episodes:
            continue
        if ep.start is None or not ep.truth:
            continue
        mine = [t for t in tags if t.episode == eid]
        written.append(plot_episode(rec, eid, mine, out / f"episode-{eid:04d}.png"))
        if wire is None:
            wire = Recording.load(rec.path, wire=True) if not rec.wire else rec
        frames = recorded_frames(wire, eid)
        if frames:
            at = min((t.first_step for t in mine), default=len(frames) // 2)
            at = max(0, min(at, len(frames) - 1))
            p = out / f"episode-{eid:04d}-scene-step{frames[at].step:03d}.png"
            save_png(frames[at], p, dpi=80)
            written.append(p)
    return written
