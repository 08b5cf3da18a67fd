"""A networked run's plan (issue 15): a method that sends nothing runs once per seed, on a quiet
channel, and its result is reported under every condition, so the rows equal ``run_bench``'s
(which skips the same repeats) while fewer episodes go through the processes."""

from __future__ import annotations

from dataclasses import asdict

from agentcomm.bench.conditions import BenchSettings
from agentcomm.bench.sweep import run_bench
from agentcomm.protocol.lockstep import run_episode_in_memory
from agentcomm.protocol.plan import plan_episodes, record_of, report, report_rows
from agentcomm.settings import ChannelSettings


def _networked_rows(settings: BenchSettings) -> list[dict]:
    """The rows a networked run reports: each planned episode through the wire messages of
    every role (in memory), its record, then :func:`report`."""
    records = {}
    for p in plan_episodes(settings):
        scores, load = run_episode_in_memory(p.spec)
        records[p.spec.episode] = record_of(p, scores, load)
    return [asdict(r) for r in report(settings, records)]


def test_no_comm_runs_once_and_is_reported_under_every_condition():
    s = BenchSettings(tasks=("nav",), methods=("full", "no-comm"),
                      channel=ChannelSettings(loss=0.8), episodes=2)
    planned = plan_episodes(s)
    assert [(p.spec.method, p.spec.settings.is_clean()) for p in planned] == [
        ("full", True), ("full", True), ("full", False), ("full", False),
        ("no-comm", True), ("no-comm", True)]
    assert [p.spec.episode for p in planned] == list(range(6))
    rows = report_rows(s)
    assert [(r.episode, r.label) for r in rows] == [
        (0, "clean"), (1, "clean"), (2, "loss=0.8"), (3, "loss=0.8"),
        (4, "clean"), (5, "clean"), (4, "loss=0.8"), (5, "loss=0.8")]
    assert _networked_rows(s) == [asdict(r) for r in run_bench(s).episodes]


def test_a_sweep_reports_no_comm_at_every_level_as_bench_does():
    s = BenchSettings(tasks=("search",), methods=("no-comm",), sweep=("latency",), episodes=1)
    assert len(plan_episodes(s)) == 1 and len(report_rows(s)) == 11
    assert _networked_rows(s) == [asdict(r) for r in run_bench(s).episodes]


def test_the_clean_level_of_every_swept_dimension_runs_once_as_in_bench():
    """Level 0 of each dimension is the same clean channel: its episodes run once, as
    ``run_bench`` runs them, and are reported under every dimension's level 0."""
    s = BenchSettings(tasks=("nav",), methods=("full", "no-comm"), sweep=("loss", "latency"),
                      episodes=2, task_params={"nav": {"n_steps": 6}})
    planned, rows = plan_episodes(s), report_rows(s)
    assert len(planned) == run_bench(s).unique_episodes == 2 * (11 + 11 - 1) + 2
    assert len(rows) == 2 * 22 * 2
    clean = [r for r in rows if r.condition.level == 0 and r.episode < 42]
    assert [r.condition.impairment for r in clean] == ["loss"] * 2 + ["latency"] * 2
    assert [r.episode for r in clean] == [0, 1, 0, 1]  # loss's level 0, reported again
    assert len({p.spec.episode for p in planned}) == len(planned)
    assert _networked_rows(s) == [asdict(r) for r in run_bench(s).episodes]


def test_ups_summary_says_why_fewer_episodes_run_than_rows():
    from agentcomm.protocol.plan import why_fewer
    readme = BenchSettings(tasks=("search",), methods=("full", "no-comm"),
                           channel=ChannelSettings(loss=0.8))
    assert why_fewer(readme) == "a method that sends nothing runs once for every condition"
    sweeps = BenchSettings(tasks=("nav",), methods=("full",), sweep=("loss", "latency"))
    assert why_fewer(sweeps) == "the clean level 0 of the swept dimensions runs once for all " \
        "of them"
    both = BenchSettings(tasks=("nav",), methods=("no-comm", "full"), sweep=("loss", "stale"))
    assert why_fewer(both).count(";") == 1
    for none in (BenchSettings(tasks=("nav",), methods=("full",), sweep=("loss",)),
                 BenchSettings(tasks=("nav",), methods=("no-comm",))):
        assert why_fewer(none) == "" and len(plan_episodes(none)) == len(report_rows(none))


def test_one_condition_or_a_sending_method_plans_every_episode():
    alone = BenchSettings(tasks=("nav",), methods=("no-comm",), episodes=3)
    assert [p.spec.settings for p in plan_episodes(alone)] == [c.channel for c in
                                                                alone.conditions()] * 3
    sending = BenchSettings(tasks=("nav",), methods=("event", "resilient"),
                            channel=ChannelSettings(latency_ms=80.0), episodes=2)
    assert len(plan_episodes(sending)) == len(report_rows(sending)) == 8
    assert [r.episode for r in report_rows(sending)] == list(range(8))


def test_a_cut_short_run_reports_only_the_rows_it_has():
    s = BenchSettings(tasks=("nav",), methods=("no-comm",), channel=ChannelSettings(loss=0.5),
                      episodes=2)
    p = plan_episodes(s)[1]
    scores, load = run_episode_in_memory(p.spec)
    got = report(s, {1: record_of(p, scores, load)})
    assert [(r.condition, r.seed) for r in got] == [("clean", 43), ("loss=0.5", 43)]


def test_shards_split_the_plan_round_robin_and_cover_it_once():
    """``up --shards K``: every planned episode runs in exactly one pipeline, with its plan
    id, and the pipelines get the same mix (a condition's seeds alternate between them)."""
    import pytest

    from agentcomm.protocol.plan import Shard
    s = BenchSettings(tasks=("nav",), methods=("full", "no-comm"), sweep=("loss",),
                      episodes=3, task_params={"nav": {"n_steps": 6}})
    planned = plan_episodes(s)
    parts = [Shard(i, 3).of(planned) for i in range(3)]
    ids = sorted(p.spec.episode for part in parts for p in part)
    assert ids == [p.spec.episode for p in planned]          # all, none twice
    assert [p.spec.episode for p in parts[1]][:3] == [1, 4, 7]
    assert max(map(len, parts)) - min(map(len, parts)) <= 1
    # the rows of the merged records are the rows of one pipeline's
    records = {}
    for part in parts:
        for p in part:
            records[p.spec.episode] = record_of(p, *run_episode_in_memory(p.spec))
    assert [asdict(r) for r in report(s, records)] == [asdict(r) for r in run_bench(s).episodes]
    for bad in ((0, 0), (3, 3), (-1, 2)):
        with pytest.raises(ValueError, match="need 0 <= index < count"):
            Shard(*bad)


def test_auto_shards_one_per_core_only_where_a_split_changes_nothing_the_user_gets():
    """``up --shards auto`` (agentcomm.protocol.plan.auto_shards): a long lockstep run that
    records nothing and starts every role here gets one pipeline per core (at most 8, never
    more than it has episodes); anything else, or a short run, gets one."""
    from agentcomm.protocol.plan import AUTO_SHARDS_MAX, LONG_RUN, auto_shards
    long_run = dict(lockstep=True, recording=False, local=True)
    assert auto_shards(LONG_RUN, 2, **long_run) == 2
    assert auto_shards(LONG_RUN - 1, 2, **long_run) == 1
    assert auto_shards(29_700, 1, **long_run) == 1
    assert auto_shards(29_700, 64, **long_run) == AUTO_SHARDS_MAX
    assert auto_shards(29_700, 0, **long_run) == 1  # no affinity known: still runs
    for other in ({"lockstep": False}, {"recording": True}, {"local": False}):
        assert auto_shards(29_700, 2, **{**long_run, **other}) == 1, other
    from agentcomm.protocol.plan import CONCURRENCY_LONG, CONCURRENCY_SHORT, auto_concurrency
    assert auto_concurrency(LONG_RUN, lockstep=True) == CONCURRENCY_LONG
    assert auto_concurrency(LONG_RUN - 1, lockstep=True) == CONCURRENCY_SHORT
    assert auto_concurrency(29_700, lockstep=False) == CONCURRENCY_SHORT
