"""``agentcomm replay FILE``: re-run every episode and compare every record, not only scores.

Under the lockstep clock every channel decision is a pure function of the seed (loss, delay,
truncation, stale memory, corruption, which copy is handed), and so is everything the agents
and the world do.  So each recorded episode is run again in process from its recorded task,
method, channel settings and seed, through the same recorder code (into a scratch file), and
every record of the replay is compared with the recorded one, field by field:

- every copy decision (``/agentcomm/channel/tx``: sent or dropped, reason, kept, arrival),
- every delivery (``/agentcomm/channel/rx``: delivered, stale repeat, discarded, which copy,
  its age, the elements corrupted),
- the ground truth of every step (``/agentcomm/env/truth``),
- every recorded decision (``/agentcomm/decisions``, when the recording has them),
- the scores.

A copy the recording says was dropped while the seed says it was delivered (or any other
edit) is found, and the first disagreeing record is named.  Realtime episodes depend on
timing, not only on the seed: they are re-run against their recorded channel decisions
(:mod:`agentcomm.record.replay`) and their scores and decisions are compared.
"""

from __future__ import annotations

import math
import tempfile
from collections.abc import Iterable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from agentcomm.record import schemas as S
from agentcomm.record.reader import Episode, Recording
from agentcomm.record.replay import TOLERANCE, ReplayError, build_groups, run_group
from agentcomm.record.trace import run_episodes
from agentcomm.record.writer import Recorder

#: How records are matched: the fields that identify one (the rest must be equal).
KEYS = {"tx": ("step", "link", "copy"), "rx": ("step", "link"), "truth": ("step",),
        "decisions": ("step", "node")}
TOPICS = {"tx": S.TOPIC_TX, "rx": S.TOPIC_RX, "truth": S.TOPIC_TRUTH,
          "decisions": S.TOPIC_DECISIONS}


@dataclass(frozen=True)
class Difference:
    """One record that disagrees: where, and both versions (None: absent on that side)."""

    episode: int
    topic: str
    key: dict[str, Any]
    recorded: dict[str, Any] | None
    replayed: dict[str, Any] | None

    @property
    def step(self) -> int:
        return int(self.key.get("step", -1))

    def describe(self) -> str:
        where = ", ".join(f"{k} {v}" for k, v in self.key.items())
        if self.recorded is None:
            return (f"episode {self.episode} {self.topic} ({where}): the replay has a record "
                    f"the recording lacks: {_short(self.replayed)}")
        if self.replayed is None:
            return (f"episode {self.episode} {self.topic} ({where}): recorded "
                    f"{_short(self.recorded)}, which the replay does not produce")
        fields = _differing(self.recorded, self.replayed)
        return (f"episode {self.episode} {self.topic} ({where}): "
                + "; ".join(f"{k} recorded {self.recorded.get(k)!r}, replayed "
                            f"{self.replayed.get(k)!r}" for k in fields))


@dataclass
class EpisodeCheck:
    episode: int
    seed: int
    condition: str
    method: str
    mode: str  # "seeded" (lockstep: every record) or "trace" (realtime: decisions from the log)
    compared: dict[str, int] = field(default_factory=dict)  # records compared per kind
    differences: list[Difference] = field(default_factory=list)
    recorded_scores: dict[str, float] | None = None
    replayed_scores: dict[str, float] = field(default_factory=dict)
    #: The run itself flagged the episode's timing (realtime: late copies or actions, overrun
    #: steps): the host changed what the agents got when, which no replay can reproduce.
    timing_flagged: bool = False

    @property
    def host_changed(self) -> bool:
        """Only the scores differ, and the run had flagged the episode's timing."""
        return self.timing_flagged and not self.differences and self.scores_match is False

    @property
    def scores_match(self) -> bool | None:
        if self.recorded_scores is None:
            return None
        keys = set(self.recorded_scores) & set(self.replayed_scores)
        return bool(keys) and all(math.isclose(self.recorded_scores[k], self.replayed_scores[k],
                                               rel_tol=0, abs_tol=TOLERANCE) for k in keys)

    @property
    def ok(self) -> bool:
        return not self.differences and self.scores_match is not False

    def first(self) -> str | None:
        if self.differences:
            return min(self.differences, key=lambda d: (d.step, _ORDER[d.topic])).describe()
        if self.scores_match is False:
            return (f"episode {self.episode} {S.TOPIC_EPISODE_END}: scores recorded "
                    f"{self.recorded_scores}, replayed {self.replayed_scores}")
        return None


_ORDER = {S.TOPIC_TX: 0, S.TOPIC_RX: 1, S.TOPIC_DECISIONS: 2, S.TOPIC_TRUTH: 3}


@dataclass
class Verification:
    checks: list[EpisodeCheck]
    skipped: dict[int, str] = field(default_factory=dict)

    @property
    def failed(self) -> list[EpisodeCheck]:
        return [c for c in self.checks if not c.ok]

    def first(self) -> str | None:
        for c in self.checks:
            if not c.ok:
                return c.first()
        return None


def _short(obj: dict[str, Any] | None) -> str:
    if obj is None:
        return "nothing"
    return ", ".join(f"{k}={v}" for k, v in obj.items() if k not in ("episode",))[:160]


def _differing(a: dict[str, Any], b: dict[str, Any]) -> list[str]:
    return [k for k in dict.fromkeys([*a, *b]) if a.get(k) != b.get(k)]


def _index(rows: Iterable[dict[str, Any]], keys: tuple[str, ...]
           ) -> dict[tuple, list[dict[str, Any]]]:
    out: dict[tuple, list[dict[str, Any]]] = {}
    for r in rows:
        out.setdefault(tuple(r.get(k) for k in keys), []).append(r)
    return out


def compare(kind: str, eid: int, recorded: list[dict], replayed: list[dict], *,
            subset: bool = False) -> tuple[int, list[Difference]]:
    """Records of one kind, matched by :data:`KEYS`; ``subset``: only the fields the recorded
    record has are compared (networked truth lacks what only in-process runs record)."""
    keys = KEYS[kind]
    a, b = _index(recorded, keys), _index(replayed, keys)
    diffs = []
    for k in sorted(set(a) | set(b), key=lambda t: tuple(-1 if v is None else v if
                                                         isinstance(v, int) else str(v)
                                                         for v in t)):
        ra, rb = a.get(k, []), b.get(k, [])
        for i in range(max(len(ra), len(rb))):
            x = ra[i] if i < len(ra) else None
            y = rb[i] if i < len(rb) else None
            if x is not None and y is not None:
                y_cmp = {f: y.get(f) for f in x} if subset else y
                if x == y_cmp:
                    continue
                y = y_cmp
            diffs.append(Difference(eid, TOPICS[kind], dict(zip(keys, k, strict=True)), x, y))
    return len(recorded), diffs


def _scores(ep: Episode) -> dict[str, float] | None:
    if ep.end is None or not ep.end.get("scores"):
        return None
    return {k: float(v) for k, v in ep.end["scores"].items() if isinstance(v, (int, float))}


def _strip(rows: list[dict]) -> list[dict]:
    return [{k: v for k, v in r.items() if k != "episode"} for r in rows]


def verify(rec: Recording, episodes: set[int] | None = None) -> Verification:
    groups, skipped = build_groups(rec, None, None, episodes, seeded=True)
    checks: list[EpisodeCheck] = []
    with tempfile.TemporaryDirectory(prefix="agentcomm-replay-") as tmp:
        for gi, g in enumerate(groups):
            seeded = [e for e in g.episodes
                      if (rec.episodes[e].start or {}).get("clock", "lockstep") != "realtime"]
            trace = [e for e in g.episodes if e not in seeded]
            if seeded:
                checks += _seeded(rec, g, seeded, Path(tmp) / f"g{gi}.mcap")
            if trace:
                checks += _traced(rec, g, trace)
    checks.sort(key=lambda c: c.episode)
    return Verification(checks, skipped)


def _seeded(rec: Recording, g, ids: list[int], scratch: Path) -> list[EpisodeCheck]:
    idx = [g.episodes.index(e) for e in ids]
    settings = [g.settings[i] for i in idx]
    seeds = [g.seeds[i] for i in idx]
    with Recorder(scratch, run={"mode": "replay"}, raw=False, scene=False,
                  decisions=any(rec.episodes[e].decisions for e in ids)) as obs:
        result = run_episodes(g.task, g.method, settings, seeds, observer=obs, episodes=ids,
                              policy=g.policy)
    again = Recording.load(scratch)
    out = []
    for j, e in enumerate(ids):
        ep, rp = rec.episodes[e], again.episodes[e]
        c = EpisodeCheck(e, seeds[j], settings[j].label(), g.recorded_method, "seeded",
                         recorded_scores=_scores(ep),
                         replayed_scores={k: float(v[j]) for k, v in result.scores.items()})
        for kind in ("tx", "rx", "truth", "decisions"):
            recorded = _strip(getattr(ep, kind))
            if kind == "decisions" and not recorded:
                continue
            # An episode cut off (the recorder or proxy killed) is compared, kind by kind, up
            # to where that kind's records end, its last step possibly part-written: the
            # streams reach the recorder apart (a networked run's decisions come up to 16
            # steps at a time, after the copies), so one cut for all would miss a tail that
            # was never written rather than changed.
            cut = None if ep.end is not None else max((x["step"] for x in recorded),
                                                      default=-1)
            replayed = _strip(getattr(rp, kind))
            if cut is not None:
                replayed = [x for x in replayed if x["step"] <= cut]
            n, diffs = compare(kind, e, recorded, replayed, subset=kind == "truth")
            if cut is not None:
                diffs = [d for d in diffs if not (d.recorded is None and d.step == cut)]
            c.compared[kind] = n
            c.differences += diffs
        out.append(c)
    return out


def _traced(rec: Recording, g, ids: list[int]) -> list[EpisodeCheck]:
    """Realtime episodes: the recorded decisions drive the channel; scores (and decisions,
    when recorded) are compared."""
    from agentcomm.record.replay import Group

    idx = [g.episodes.index(e) for e in ids]
    sub = Group(g.task, g.method, g.recorded_method, ids, [g.seeds[i] for i in idx],
                [g.settings[i] for i in idx], policy=g.policy)
    res = run_group(sub, rec)
    out = []
    for j, e in enumerate(ids):
        ep = rec.episodes[e]
        out.append(EpisodeCheck(e, sub.seeds[j], sub.settings[j].label(), g.recorded_method,
                                "trace", compared={"tx": len(ep.tx)},
                                recorded_scores=_scores(ep),
                                replayed_scores={k: float(v[j]) for k, v in res.scores.items()},
                                timing_flagged=bool(((ep.end or {}).get("result") or {})
                                                    .get("timing_flagged"))))
    return out


__all__ = ["Difference", "EpisodeCheck", "ReplayError", "Verification", "compare", "verify"]
