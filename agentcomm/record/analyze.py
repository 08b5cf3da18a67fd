"""``agentcomm analyze``: failure-mode tags (SPEC.md §6) of a recording.

The tagging rules are :mod:`agentcomm.failures` (one implementation for the benchmark and for
recordings).  Their input arrays are rebuilt by replaying each recorded episode against its
recorded channel decisions (:mod:`agentcomm.record.replay`): what the channel did comes from the
log.  What the agents decided (their decoded directives, the team output) is read from the
recording where it has it (issue 12: networked agents report it, the in-process recorder writes
it) and recomputed by the same pure code the agents ran where it does not (older files, files
recorded with ``--record-exclude /agentcomm/decisions``).  Ground truth recorded per step is
cross-checked against the replay where present.
"""

from __future__ import annotations

import json
from collections import defaultdict
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

from mcap.writer import CompressionType, Writer

from agentcomm import failures
from agentcomm.record import schemas as S
from agentcomm.record.foxglove import LOG, WARNING
from agentcomm.record.reader import Recording
from agentcomm.record.replay import replay
from agentcomm.record.verify import verify


@dataclass
class Tag:
    episode: int
    agent: int
    first_step: int
    last_step: int
    kind: str
    evidence: dict[str, Any]
    task: str
    method: str
    condition: str

    def as_dict(self) -> dict[str, Any]:
        return asdict(self)


@dataclass
class Frequency:
    task: str
    method: str
    condition: str
    kind: str
    episodes: int
    tags: int
    episodes_tagged: int

    @property
    def fraction(self) -> float:
        return self.episodes_tagged / self.episodes if self.episodes else 0.0


@dataclass
class Analysis:
    tags: list[Tag]
    frequencies: list[Frequency]
    truth_mismatches: list[str] = field(default_factory=list)
    skipped: dict[int, str] = field(default_factory=dict)
    #: The first record the recording and a seeded replay disagree on (None: they agree).
    disagreement: str | None = None
    #: Episodes whose recorded decisions were used (the others: a replay's).
    recorded: list[int] = field(default_factory=list)

    @property
    def recorded_decisions(self) -> int:
        return len(self.recorded)

    def decision_source(self, episode: int) -> str:
        """Where the agents' decisions the tags of ``episode`` read came from."""
        return "recorded" if episode in self.recorded else "replay"


def _check_truth(rec: Recording, group, trace) -> list[str]:
    """Recorded positions/progress (after step t) must equal the replayed ones (start of t+1)."""
    bad = []
    if "pos" not in trace:
        return bad
    n_t = trace["pos"].shape[1]
    for i, eid in enumerate(group.episodes):
        for row in rec.episodes[eid].truth:
            t = row.get("step")
            if "pos" not in row or t is None or not 0 <= t < n_t:
                continue
            pos = trace["pos"][i, t + 1] if t + 1 < n_t else None
            prog = (trace["progress"][i, t + 1] if t + 1 < n_t
                    else trace.get("final_progress", trace["progress"][:, -1])[i])
            if (pos is not None and pos.tolist() != row["pos"]) or (
                    "progress" in row and prog.tolist() != row["progress"]):
                bad.append(f"episode {eid} step {t}")
                break
    return bad


def _use_recorded_decisions(rec: Recording, group, trace) -> list[int]:
    """Where the recording has what the agents decided, the tags use it instead of the
    replay's (what happened, not what would happen again); returns the episodes.

    NAV, SEARCH: each agent's decoded directive (``/agentcomm/decisions``, from the agents
    themselves in networked runs).  CP: the team's fused output per step (the ``team`` of
    ``/agentcomm/env/truth``, which the environment takes from the agents' actions)."""
    used = []
    if "directive" in trace:
        d = trace["directive"]
        for i, eid in enumerate(group.episodes):
            rows = [x for x in rec.episodes[eid].decisions if x.get("role") == "agent"
                    and "directive" in x]
            for x in rows:
                if 0 <= x["step"] < d.shape[1] and 0 <= x["node"] < d.shape[2]:
                    d[i, x["step"], x["node"]] = x["directive"]
            if rows:
                used.append(eid)
    elif "team" in trace:
        team = trace["team"]
        for i, eid in enumerate(group.episodes):
            rows = [x for x in rec.episodes[eid].truth if isinstance(x.get("team"), list)
                    and isinstance(x.get("step"), int) and 0 <= x["step"] < team.shape[1]]
            for x in rows:
                team[i, x["step"]] = False
                cells = [c for c in x["team"] if isinstance(c, int) and 0 <= c < team.shape[2]]
                team[i, x["step"], cells] = True
            if rows:
                used.append(eid)
    return used


def analyze(rec: Recording, thresholds: failures.Thresholds | None = None, *,
            check: bool = True) -> Analysis:
    """Tags of every episode; ``check`` also compares every record with a replay (the tags
    describe the replay, so a recording that disagrees gets a warning)."""
    rp = replay(rec, trace=True)
    used: list[int] = []
    tags: list[Tag] = []
    freq: list[Frequency] = []
    truth_bad: list[str] = []
    for g in rp.groups:
        task = g.task
        trace = g.result.trace
        used += _use_recorded_decisions(rec, g, trace)
        truth_bad += _check_truth(rec, g, trace)
        raw = failures.tag_batch(trace, task.name, thresholds=thresholds,
                                 grid_size=getattr(task, "g", 20),
                                 link_receiver=task.topology.link_receiver)
        conds = [s.label() for s in g.settings]
        for t in raw:
            tags.append(Tag(g.episodes[t.episode], t.agent, t.first_step, t.last_step, t.kind,
                            t.evidence, task.name, g.method.name, conds[t.episode]))
        by_cond: dict[str, list[int]] = defaultdict(list)
        for i, c in enumerate(conds):
            by_cond[c].append(g.episodes[i])
        for c, eps in by_cond.items():
            for kind in failures.TASK_KINDS.get(task.name, ()):
                mine = [t for t in tags if t.kind == kind and t.condition == c
                        and t.method == g.method.name and t.task == task.name
                        and t.episode in set(eps)]
                freq.append(Frequency(task.name, g.method.name, c, kind, len(eps), len(mine),
                                      len({t.episode for t in mine})))
    tags.sort(key=lambda t: (t.episode, t.agent, t.first_step, t.kind))
    disagreement = verify(rec).first() if check else None
    return Analysis(tags, freq, truth_bad, rp.skipped, disagreement, sorted(used))


def tags_path(path: str | Path) -> Path:
    p = Path(path)
    return p.with_name(p.name[: -len(p.suffix)] + ".tags" + p.suffix if p.suffix else
                       p.name + ".tags.mcap")


def _stamp(ns: int) -> dict[str, int]:
    return {"sec": ns // 1_000_000_000, "nsec": ns % 1_000_000_000}


def write_tags(rec: Recording, analysis: Analysis, out: str | Path) -> Path:
    """The tags as foxglove.Event messages on /agentcomm/tags and foxglove.Log messages on
    /agentcomm/log (Foxglove's log panel), each at the recorded time of its first step."""
    out = Path(out)
    with open(out, "wb") as f:
        w = Writer(f, compression=CompressionType.ZSTD)
        w.start(profile=S.PROFILE, library="agentcomm analyze")
        name, schema = S.FOXGLOVE_EVENT
        sid = w.register_schema(name, "jsonschema", S.schema_bytes(schema))
        cid = w.register_channel(S.TOPIC_TAGS, "json", sid)
        lname, lschema = LOG
        log_cid = w.register_channel(S.TOPIC_LOG, "json", w.register_schema(
            lname, "jsonschema", S.schema_bytes(lschema)))
        w.add_metadata("agentcomm.analyze", {"source": str(rec.path),
                                             "tags": str(len(analysis.tags))})
        for seq, t in enumerate(analysis.tags):
            steps = rec.episodes[t.episode].step_ns
            t0 = steps.get(t.first_step, rec.episodes[t.episode].first_ns or 0)
            t1 = steps.get(t.last_step, t0)
            meta = {"kind": t.kind, "episode": t.episode, "agent": t.agent,
                    "first_step": t.first_step, "last_step": t.last_step, "task": t.task,
                    "method": t.method, "condition": t.condition,
                    "evidence": json.dumps(t.evidence, sort_keys=True)}
            body = {"timestamp": _stamp(t0), "duration": _stamp(max(t1 - t0, 0)),
                    "metadata": [{"key": k, "value": str(v)} for k, v in meta.items()]}
            w.add_message(cid, t0, json.dumps(body).encode(), t0, seq)
            who = "team" if t.agent < 0 else f"agent {t.agent}"
            evidence = ", ".join(f"{k}={v:g}" if isinstance(v, float) else f"{k}={v}"
                                 for k, v in t.evidence.items())
            line = {"timestamp": _stamp(t0), "level": WARNING, "name": f"episode {t.episode}",
                    "message": f"{t.kind}: {who}, steps {t.first_step}-{t.last_step}"
                               + (f" ({evidence})" if evidence else ""),
                    "file": t.kind, "line": t.first_step}
            w.add_message(log_cid, t0, json.dumps(line).encode(), t0, seq)
        w.finish()
    return out
