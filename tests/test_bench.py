"""The bench layer: conditions, sweeps, NPD, deduplication and result files."""

from __future__ import annotations

import hashlib
import json
import math
from dataclasses import asdict

import numpy as np
import pytest

from agentcomm.bench.conditions import (
    ALL_DIMENSIONS,
    BenchSettings,
    expand,
    fixed_conditions,
    sweep_conditions,
)
from agentcomm.bench.results import (
    EPISODE_FIELDS,
    REQUIRED_FIELDS,
    SUMMARY_FIELDS,
    _csv,
    json_document,
    load_results,
    write_results,
)
from agentcomm.bench.runner import run_batch
from agentcomm.bench.sweep import run_bench
from agentcomm.methods import make_method
from agentcomm.metrics import summarize
from agentcomm.settings import DIMENSIONS, LEVELS, ChannelSettings, SettingsError
from agentcomm.tasks import make_task

SPEC_LEVELS = {
    "latency": ("latency_ms", [50.0 * k for k in range(11)]),
    "loss": ("loss", [0.08 * k for k in range(11)]),
    "bandwidth": ("bandwidth", [0.1 * k for k in range(11)]),
    "async": ("async_steps", list(range(11))),
    "stale": ("stale_steps", [2 * k for k in range(11)]),
    "conflict": ("conflict", [0.04 * k for k in range(11)]),
}


@pytest.mark.parametrize("dim", list(SPEC_LEVELS))
def test_sweep_levels_are_the_11_spec_severities(dim):
    field, want = SPEC_LEVELS[dim]
    conds = sweep_conditions((dim,), ChannelSettings())
    assert LEVELS == 11 and len(conds) == 11
    assert [c.level for c in conds] == list(range(11))
    np.testing.assert_allclose([c.severity for c in conds], want, atol=1e-12)
    np.testing.assert_allclose([getattr(c.channel, field) for c in conds], want, atol=1e-12)
    assert all(c.impairment == dim for c in conds)
    assert conds[0].channel.is_clean()
    # only the swept field is set
    for c in conds[1:]:
        assert set(c.channel.active()) == {field}
    if DIMENSIONS[dim].integer:
        assert all(isinstance(c.severity, int) for c in conds)


def test_sweep_on_top_of_a_fixed_base():
    base = ChannelSettings(latency_ms=100)
    conds = sweep_conditions(("loss",), base)
    assert all(c.channel.latency_ms == 100 for c in conds)
    assert conds[4].channel.loss == pytest.approx(0.32)


def test_fixed_condition_has_a_clean_reference():
    conds = fixed_conditions(ChannelSettings(loss=0.5))
    assert [c.impairment for c in conds] == ["clean", "loss"]
    assert conds[0].channel.is_clean() and conds[1].severity == 0.5
    assert len(fixed_conditions(ChannelSettings())) == 1


def test_bench_settings_validation():
    for kw, msg in [({"episodes": 0}, "--episodes 0 is out of range: valid range is 1"),
                    ({"n_agents": 0}, "--agents 0 is out of range"),
                    ({"tasks": ()}, "no task given"),
                    ({"sweep": ("baz",)}, "unknown impairment dimension 'baz'"),
                    ({"sweep": ("loss",), "channel": ChannelSettings(loss=0.1)},
                     "--sweep loss sweeps loss"),
                    ({"seed": -1}, "--seed")]:
        with pytest.raises(SettingsError, match=msg):
            BenchSettings(**kw)
    with pytest.raises(SettingsError, match="unknown task 'foo'; choose from cp, nav, search"):
        expand(["foo"], ("cp", "nav", "search"), "task")
    assert expand(["all"], ALL_DIMENSIONS, "d") == ALL_DIMENSIONS
    assert expand(["x.y:Z", "full", "full"], ("full",), "method", allow_custom=True) == (
        "x.y:Z", "full")
    assert BenchSettings(episodes=3, seed=42).seeds() == [42, 43, 44]
    s = BenchSettings(tasks=("cp",), sweep=("loss",), channel=ChannelSettings(latency_ms=40))
    assert BenchSettings.from_dict(json.loads(json.dumps(s.to_dict()))) == s


def test_episodes_use_seed_42_plus_e_and_carry_their_fields():
    res = run_bench(BenchSettings(tasks=("nav",), methods=("full",), episodes=4,
                                  channel=ChannelSettings(loss=0.3)))
    assert len(res.episodes) == 8                      # clean reference + the fixed condition
    direct = run_batch(make_task("nav"), make_method("full"), [ChannelSettings(loss=0.3)] * 4,
                       [42, 43, 44, 45]).scores["performance"]
    lossy = [r for r in res.episodes if r.impairment == "loss"]
    assert [r.seed for r in lossy] == [42, 43, 44, 45] and [r.episode for r in lossy] == [0, 1,
                                                                                           2, 3]
    assert [r.performance for r in lossy] == direct.tolist()
    assert all(r.task == "nav" and r.method == "full" and r.severity == 0.3 for r in lossy)


def test_npd_against_level_0():
    res = run_bench(BenchSettings(tasks=("nav",), methods=("full", "resilient"), sweep=("loss",),
                                  episodes=6))
    for method in ("full", "resilient"):
        perf = {}
        for r in res.episodes:
            if r.method == method:
                perf.setdefault(r.level, []).append(r.performance)
        p0 = float(np.mean(perf[0]))
        for s in (s for s in res.summary if s.method == method):
            assert s.n == 6
            assert s.mean == pytest.approx(np.mean(perf[s.level]))
            assert s.npd == pytest.approx((p0 - s.mean) / p0 * 100)
            ref = summarize(perf[s.level])
            assert (s.std, s.ci95) == (pytest.approx(ref.std), pytest.approx(ref.ci95))
        top = next(s for s in res.summary if s.method == method and s.level == 10)
        assert top.npd > 0
    # fixed conditions: NPD against the clean reference
    res = run_bench(BenchSettings(tasks=("nav",), methods=("full",), episodes=6,
                                  channel=ChannelSettings(latency_ms=300)))
    clean, lat = sorted(res.summary, key=lambda s: s.impairment != "clean")
    assert clean.npd == 0 and lat.npd == pytest.approx((clean.mean - lat.mean) / clean.mean * 100)


SMALL_SWEEP = BenchSettings(tasks=("cp", "nav", "search"), methods=("no-comm", "full",
                                                                     "resilient"),
                            sweep=ALL_DIMENSIONS, episodes=2)
#: sha256 of results.csv of SMALL_SWEEP.  Per-episode results are the benchmark's output: a
#: change (a rule, a draw, a task, a method) must be deliberate.  If it is, update this digest
#: in the same commit and say why; a pure speed-up must leave it unchanged.
GOLDEN_SWEEP = "f34669e6cb2e14eddf28d7758e37e3d8e5a5b761b265d9a1515869f8255b1a3e"


@pytest.fixture(scope="module")
def small_sweep():
    return run_bench(SMALL_SWEEP)


def test_dedup_equals_running_every_condition_separately(small_sweep):
    """The sweep runs the clean level-0 of every dimension once and silent methods once; the
    per-episode results must equal an independent run of each condition in its own batch."""
    res, eps = small_sweep, 2
    tasks, methods = SMALL_SWEEP.tasks, SMALL_SWEEP.methods
    n_cond = 6 * 11
    assert len(res.episodes) == len(tasks) * len(methods) * n_cond * eps
    # dedup happened: clean level-0 of 6 dims -> 1, silent method -> 1 condition
    per_talking = (n_cond - 5) * eps
    assert res.unique_episodes == len(tasks) * (2 * per_talking + eps)
    by_key = {(r.task, r.method, r.impairment, r.level, r.episode): r for r in res.episodes}
    # every level 0 (the deduplicated ones) and a spread of the others, each in its own batch
    conds = [c for c in sweep_conditions(ALL_DIMENSIONS, ChannelSettings())
             if c.level in (0, 1, 5, 10)]
    assert len(conds) == 24
    for t in ("cp", "nav"):
        task = make_task(t)
        for m in methods:
            for c in conds:
                sep = run_batch(task, make_method(m), [c.channel] * eps, [42 + e for e in
                                                                          range(eps)])
                for e in range(eps):
                    r = by_key[(t, m, c.impairment, c.level, e)]
                    assert r.performance == sep.scores["performance"][e], (t, m, c.label, e)
                    assert r.messages_per_step == sep.messages_per_step[e]
                    assert r.wire_bytes_per_step == sep.wire_bytes_per_step[e]
                    if t == "cp":
                        assert r.precision == sep.scores["precision"][e]
                        assert r.recall == sep.scores["recall"][e]
                    else:
                        assert r.precision is None and r.recall is None


def test_golden_per_episode_results(small_sweep):
    # The result columns; the timing columns (issue 11) are zero in process.
    assert all(not r.timing_flagged and r.late_copies == r.overrun_steps == 0
               for r in small_sweep.episodes)
    text = _csv(small_sweep.episodes, REQUIRED_FIELDS)
    digest = hashlib.sha256(text.encode()).hexdigest()
    assert digest == GOLDEN_SWEEP, (
        "per-episode results of a small sweep changed. If that is intended (a rule or a task "
        "changed), update GOLDEN_SWEEP in tests/test_bench.py and say why in the commit; a "
        "speed-up must not change them.")


def test_run_bench_is_deterministic_and_labels_conditions():
    s = BenchSettings(tasks=("search",), methods=("compressed", "event"), sweep=("async",),
                      episodes=3)
    a, b = run_bench(s), run_bench(s)
    assert [asdict(r) for r in a.episodes] == [asdict(r) for r in b.episodes]
    assert {r.condition for r in a.episodes} == {"clean"} | {f"async_steps={k}"
                                                             for k in range(1, 11)}


def test_result_files_round_trip(tmp_path):
    s = BenchSettings(tasks=("cp", "nav"), methods=("full",), sweep=("conflict",), episodes=2)
    res = run_bench(s)
    paths = write_results(res, tmp_path)
    assert sorted(p.name for p in paths) == ["results.csv", "runtime.json", "settings.json",
                                             "summary.csv"]
    header = (tmp_path / "results.csv").read_text().splitlines()[0].split(",")
    assert header == EPISODE_FIELDS
    assert (tmp_path / "summary.csv").read_text().splitlines()[0].split(",") == SUMMARY_FIELDS
    assert {"mean", "std", "ci95", "npd"} <= set(SUMMARY_FIELDS)
    back = load_results(tmp_path)
    assert [asdict(r) for r in back.episodes] == [asdict(r) for r in res.episodes]
    assert back.settings == s
    doc = json_document(res)
    assert set(doc) == {"settings", "episodes", "summary"}
    assert len(doc["episodes"]) == len(res.episodes)
    json.dumps(doc, allow_nan=False)      # NaN is written as null: valid JSON
    with pytest.raises(FileNotFoundError, match="no results.csv"):
        load_results(tmp_path / "nothing")


def test_nan_npd_when_clean_is_zero():
    # a condition whose clean performance is 0 cannot have an NPD: NaN, written as null
    from agentcomm.bench.sweep import EpisodeRecord, summarize_records

    recs = [EpisodeRecord("nav", "x", "loss", k, 0.1 * k, "c", 0, 42, 0.0, None, None, 0, 0, 0,
                          0) for k in (0, 1)]
    summary = summarize_records(recs)
    assert all(math.isnan(s.npd) for s in summary)


def _random_channel(rng) -> ChannelSettings:
    kw = {}
    if rng.random() < 0.5:
        kw["latency_ms"] = float(rng.choice([0, 40, 100, 500]))
    if rng.random() < 0.5:
        kw["loss"] = float(rng.choice([0.1, 0.5, 0.8]))
        if rng.random() < 0.5:
            kw["burst"] = float(rng.choice([0.0, 0.9]))
    if rng.random() < 0.3:
        kw["budget"] = float(rng.choice([0.5, 1.0, 2.0]))
    elif rng.random() < 0.4:
        kw["bandwidth"] = float(rng.choice([0.5, 0.9, 0.97, 1.0]))
    if rng.random() < 0.4:
        kw["async_steps"] = int(rng.integers(0, 6))
    if rng.random() < 0.4:
        kw["stale_steps"] = int(rng.integers(0, 6))
    if rng.random() < 0.4:
        kw["conflict"] = float(rng.choice([0.04, 0.2, 0.4]))
    return ChannelSettings(**kw)


@pytest.mark.parametrize("task_name", ["cp", "nav", "search"])
def test_run_batch_rows_equal_single_episodes_under_mixed_random_conditions(task_name):
    """Whole episodes: a batch mixing random joint impairments (and repeated seeds) gives each
    episode the result it gets alone (what the bench's grouping and the networked roles rely
    on)."""
    rng = np.random.default_rng({"cp": 1, "nav": 2, "search": 3}[task_name])
    task = make_task(task_name)
    for m in ("full", "compressed", "event", "resilient"):
        settings = [_random_channel(rng) for _ in range(12)]
        seeds = 42 + rng.integers(0, 4, 12)
        batch = run_batch(task, make_method(m), settings, seeds)
        for i in (0, 5, 11):
            one = run_batch(task, make_method(m), [settings[i]], seeds[i : i + 1])
            for k in batch.scores:
                assert one.scores[k][0] == batch.scores[k][i], (m, settings[i].label(), k)
            for f in ("messages_per_step", "payload_bits_per_step", "wire_bytes_per_step",
                      "sent_fraction"):
                assert getattr(one, f)[0] == getattr(batch, f)[i], (m, settings[i].label(), f)
