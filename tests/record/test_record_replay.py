"""Replay: the trace-driven channel reproduces recorded runs and gives other methods the same
channel realization."""

from __future__ import annotations

import json

import numpy as np
import pytest
from recordings import record
from typer.testing import CliRunner

from agentcomm.bench.runner import run_batch
from agentcomm.channel import Channel
from agentcomm.cli import app
from agentcomm.methods import make_method
from agentcomm.record import schemas as S
from agentcomm.record.reader import Recording
from agentcomm.record.replay import replay
from agentcomm.record.trace import Decisions, TraceChannel, run_episodes
from agentcomm.settings import ChannelSettings as C
from agentcomm.tasks import make_task

CASES = [
    ("nav", "full", C(loss=0.6, latency_ms=80.0)),
    ("cp", "resilient", C(conflict=0.2, async_steps=3, stale_steps=4)),
    ("search", "compressed", C(bandwidth=0.9, loss=0.3, burst=0.9)),
    ("nav", "resilient", C(budget=1.0, loss=0.4)),
    ("nav", "event", C(stale_steps=5, async_steps=4)),
]


@pytest.mark.parametrize(("task", "method", "channel"), CASES)
def test_replay_reproduces_the_recording(tmp_path, task, method, channel):
    rec = Recording.load(record(tmp_path / "r.mcap", task, method, channel, episodes=3))
    result = replay(rec)
    assert [o.match for o in result.outcomes] == [True] * 3
    assert result.groups[0].from_log == sum(len(e.tx) for e in rec.episodes.values())


@pytest.mark.parametrize("other", ["resilient", "compressed", "no-comm"])
def test_another_method_meets_the_same_channel(tmp_path, other):
    """Lockstep: the realization of a seed is fixed, so replaying another method against the
    log equals running that method in process with the same seeds."""
    cs = C(loss=0.5, latency_ms=80.0, async_steps=2, stale_steps=3, conflict=0.1)
    rec = Recording.load(record(tmp_path / "r.mcap", "nav", "full", cs, episodes=3))
    got = [o.replayed["performance"] for o in replay(rec, other).outcomes]
    want = run_batch(make_task("nav"), make_method(other), [cs] * 3, range(42, 45))
    assert got == list(want.scores["performance"])


def test_trace_channel_follows_the_log_not_the_seed():
    """A recorded realization that the seed would not give (a realtime run) is obeyed: every
    copy delivered at once despite 100 % loss settings."""
    task, method = make_task("nav"), make_method("full")
    topo, cs = task.topology, C(loss=1.0)
    links = [S.link_name(s, r) for s, r, _ in topo.links]
    tx = [{"link": ln, "step": t, "copy": 0, "reason": "in-flight", "arrival": t}
          for t in range(task.n_steps) for ln in links]
    dec = Decisions.from_records(tx, [], topo)
    ch = TraceChannel([cs], np.array([42]), topo, task.n_steps, 1, task.dim, [dec])
    got = run_episodes(task, method, [cs], [42], channel=ch).scores["performance"]
    clean = run_batch(task, method, [C()], [42]).scores["performance"]
    assert ch.from_log == task.n_steps * topo.n_links and got == clean
    # ... and a log without decisions falls back to the seeded channel exactly.
    ch = TraceChannel([cs], np.array([42]), topo, task.n_steps, 1, task.dim,
                      [Decisions.from_records([], [], topo)])
    assert (ch.lost == Channel([cs], np.array([42]), topo, task.n_steps, 1, task.dim).lost).all()


def test_delivery_records_fix_the_arrival_step():
    """Realtime recordings: the step a copy was actually handed wins over the planned one."""
    topo = make_task("nav").topology
    tx = [{"link": "coordinator:agent1", "step": 3, "copy": 0, "reason": "in-flight",
           "arrival": 3}]
    rx = [{"link": "coordinator:agent1", "step": 5, "event": "delivered", "send_step": 3,
           "copy": 0}]
    d = Decisions.from_records(tx, rx, topo)
    assert (d.link.tolist(), d.step.tolist(), d.arrival.tolist()) == ([1], [3], [5])


def test_cli_replay_exit_codes(tmp_path, nav_loss):
    runner = CliRunner()
    res = runner.invoke(app, ["replay", str(nav_loss), "--json"])
    assert res.exit_code == 0, res.output
    doc = json.loads(res.stdout)
    assert doc["mismatches"] == 0 and all(e["match"] for e in doc["episodes"])
    res = runner.invoke(app, ["replay", str(nav_loss), "--method", "resilient", "--json"])
    assert res.exit_code == 0
    doc = json.loads(res.stdout)
    assert all(e["method"] == "resilient" and e["recorded_method"] == "full"
               and e["match"] is None for e in doc["episodes"])
    assert (sum(e["replayed"]["performance"] for e in doc["episodes"])
            > sum(e["recorded"]["performance"] for e in doc["episodes"]))
    res = runner.invoke(app, ["replay", str(nav_loss), "--method", "resilient",
                              "--param", "redundancy=3"])
    assert res.exit_code == 0 and "resilient replayed" in res.stdout


def test_cli_replay_fails_when_an_outcome_differs(tmp_path):
    """Tamper with one recorded result: replay must exit 1 and name the episode."""
    from mcap.reader import make_reader
    from mcap.writer import Writer

    src = record(tmp_path / "r.mcap", "nav", "full", C(loss=0.5), episodes=2)
    dst = tmp_path / "tampered.mcap"
    with open(src, "rb") as f, open(dst, "wb") as g:
        r = make_reader(f)
        w = Writer(g)
        w.start()
        ids: dict[int, int] = {}
        summary = r.get_summary()
        sch = {sid: w.register_schema(s.name, s.encoding, s.data)
               for sid, s in summary.schemas.items()}
        for cid, c in summary.channels.items():
            ids[cid] = w.register_channel(c.topic, c.message_encoding, sch.get(c.schema_id, 0),
                                          c.metadata)
        for _, ch, m in r.iter_messages():
            data = m.data
            if ch.topic == S.TOPIC_EPISODE_END:
                obj = json.loads(data)
                if obj["episode"] == 1:
                    obj["scores"]["performance"] += 8.0
                data = json.dumps(obj).encode()
            w.add_message(ids[ch.id], m.log_time, data, m.publish_time)
        w.finish()
    res = CliRunner().invoke(app, ["replay", str(dst)])
    assert res.exit_code == 1
    assert "1 episodes differ from the recording" in " ".join(res.output.split())


def test_cli_replay_errors_name_the_fix(tmp_path, nav_loss):
    runner = CliRunner()
    res = runner.invoke(app, ["replay", str(tmp_path / "missing.mcap")])
    assert res.exit_code == 2 and "no such file" in res.output
    (tmp_path / "x.mcap").write_bytes(b"not an mcap file at all")
    res = runner.invoke(app, ["replay", str(tmp_path / "x.mcap")])
    assert res.exit_code == 2 and "not an MCAP file" in res.output
    res = runner.invoke(app, ["replay", str(nav_loss), "--method", "nope"])
    assert res.exit_code == 2 and "unknown method" in " ".join(res.output.split())
    res = runner.invoke(app, ["replay", str(nav_loss), "--param", "lambda=1"])
    assert res.exit_code == 2 and "--param needs --method" in res.output
    res = runner.invoke(app, ["replay", str(nav_loss), "--rate", "2"])
    assert res.exit_code == 2 and "add --play" in res.output
    res = runner.invoke(app, ["replay", str(nav_loss), "--play", "--method", "full"])
    assert res.exit_code == 2 and "do not apply" in res.output


@pytest.mark.parametrize(("task", "method", "channel"), CASES)
def test_run_episodes_is_run_batch(task, method, channel):
    """The recording loop is run_batch's loop: same scores, load and trace."""
    t, m = make_task(task), make_method(method)
    a = run_batch(t, m, [channel] * 2, [42, 43], trace=True)
    b = run_episodes(t, make_method(method), [channel] * 2, [42, 43], trace=True)
    for k in a.scores:
        assert (a.scores[k] == b.scores[k]).all()
    for k in ("messages_per_step", "payload_bits_per_step", "wire_bytes_per_step",
              "sent_fraction"):
        assert (getattr(a, k) == getattr(b, k)).all(), k
    for k, v in a.trace.items():
        assert (v == b.trace[k]).all(), k


# --- replay checks every record -------------------------------------------------------------

def _drops_instead_of_deliveries(path, n: int):
    """Rewrite ``n`` delivered copies as lost: their tx record says dropped (loss) and their
    delivery record is removed, consistently, as a careful forger would."""
    rec = Recording.load(path)
    victims = {(e, x["send_step"], x["link"], x["copy"]) for e, ep in rec.episodes.items()
               for x in ep.rx if x["event"] == "delivered"}
    victims = set(sorted(victims)[:n])

    def edit(topic, o):
        if topic == S.TOPIC_RX and o["event"] == "delivered" and (
                o["episode"], o["send_step"], o["link"], o["copy"]) in victims:
            return None
        if topic == S.TOPIC_TX and (o["episode"], o["step"], o["link"], o["copy"]) in victims:
            return {**o, "event": "dropped", "reason": "loss", "arrival": -1, "delay": -1,
                    "flags": []}
        return o
    return edit


def test_replay_finds_delivered_copies_rewritten_as_drops(tmp_path, nav_loss):
    from tamper import rewrite

    runner = CliRunner()
    assert runner.invoke(app, ["replay", str(nav_loss)]).exit_code == 0
    bad = tmp_path / "forged.mcap"
    assert rewrite(nav_loss, bad, _drops_instead_of_deliveries(nav_loss, 40)) == 80
    res = runner.invoke(app, ["replay", str(bad), "--json"])
    assert res.exit_code == 1, res.output
    doc = json.loads(res.stdout)
    first = doc["first_difference"]
    assert "/agentcomm/channel/tx" in first and "event recorded 'dropped', replayed 'sent'" \
        in first
    assert doc["mismatches"] >= 1
    res = runner.invoke(app, ["replay", str(bad)])
    assert res.exit_code == 1 and "first record that disagrees" in res.stderr


def test_replay_finds_a_changed_truth_record(tmp_path, nav_loss):
    from tamper import rewrite

    def edit(topic, o):
        if topic == S.TOPIC_TRUTH and o["episode"] == 2 and o["step"] == 17:
            o["agents"][1]["col"] += 1
        return o
    bad = tmp_path / "truth.mcap"
    assert rewrite(nav_loss, bad, edit) == 1
    res = CliRunner().invoke(app, ["replay", str(bad), "--json"])
    assert res.exit_code == 1, res.output
    doc = json.loads(res.stdout)
    assert doc["first_difference"].startswith(
        "episode 2 /agentcomm/env/truth (step 17): pos recorded")
    assert [e["episode"] for e in doc["episodes"] if not e["match"]] == [2]


def test_replay_finds_a_stale_repeat_or_corruption_edited(tmp_path):
    from tamper import rewrite

    path = record(tmp_path / "r.mcap", "cp", "full", C(conflict=0.1, stale_steps=2),
                  episodes=2)
    seen = {"stale": False, "corrupted": False}

    def edit(topic, o):
        if topic != S.TOPIC_RX or o["episode"] != 1:
            return o
        if o["event"] == "stale" and not seen["stale"]:
            seen["stale"] = True
            return {**o, "event": "delivered"}
        if o["corrupted"] and not seen["corrupted"]:
            seen["corrupted"] = True
            return {**o, "corrupted": o["corrupted"] - 1}
        return o
    bad = tmp_path / "bad.mcap"
    assert rewrite(path, bad, edit) == 2
    res = CliRunner().invoke(app, ["replay", str(bad), "--json"])
    assert res.exit_code == 1
    doc = json.loads(res.stdout)
    ep1 = next(e for e in doc["episodes"] if e["episode"] == 1)
    assert ep1["differences"] == 2 and doc["mismatches"] == 1


def test_analyze_warns_about_a_forged_recording(tmp_path, nav_loss):
    from tamper import rewrite

    bad = tmp_path / "forged.mcap"
    rewrite(nav_loss, bad, _drops_instead_of_deliveries(nav_loss, 40))
    res = CliRunner().invoke(app, ["analyze", str(bad), "--no-tags-file"])
    assert res.exit_code == 0 and "disagrees with a replay" in res.stderr
    res = CliRunner().invoke(app, ["analyze", str(nav_loss), "--no-tags-file"])
    assert res.exit_code == 0 and "disagrees" not in res.stderr


# --- decisions on record ----------------------------------------------------------------------

def test_decisions_are_recorded_checked_and_read_by_analyze(tmp_path):
    from tamper import rewrite

    from agentcomm.record.analyze import analyze

    path = record(tmp_path / "r.mcap", "nav", "full", C(loss=0.3), episodes=2)
    rec = Recording.load(path)
    ep = rec.episodes[0]
    agents = [x for x in ep.decisions if x["role"] == "agent"]
    coord = [x for x in ep.decisions if x["role"] == "coordinator"]
    assert len(agents) == 4 * 50 and len(coord) == 50
    # the coordinator's directive to each agent is the agent's current goal
    for x, row in zip(coord, ep.truth, strict=True):
        if x["step"] == 0:
            assert [d["cell"] for d in x["directives"]] == [g[0] for g in row["goals"]]
    # a move follows the directive when there is one: 4 = stay only on the directive's cell
    assert {x["move"] for x in agents} <= {0, 1, 2, 3, 4}
    base = analyze(rec, check=False)
    assert base.recorded_decisions == 2

    def forge(topic, o):  # agent 0 of episode 0 never decoded a directive
        if topic == S.TOPIC_DECISIONS and o["episode"] == 0 and o["node"] == 0:
            o["directive"] = -1
        return o
    bad = tmp_path / "bad.mcap"
    assert rewrite(path, bad, forge) > 20  # the steps it had one
    res = CliRunner().invoke(app, ["replay", str(bad), "--json"])
    assert res.exit_code == 1
    assert "/agentcomm/decisions (step" in json.loads(res.stdout)["first_difference"]
    forged = analyze(Recording.load(bad), check=False)
    span = [(t.first_step, t.last_step) for t in forged.tags
            if t.episode == 0 and t.agent == 0 and t.kind == "waypoint_loss"]
    before = [(t.first_step, t.last_step) for t in base.tags
              if t.episode == 0 and t.agent == 0 and t.kind == "waypoint_loss"]
    assert span != before and any(b - a >= 20 for a, b in span)  # read from the record


@pytest.mark.parametrize("channel", [
    C(loss=0.3, duplicate=0.2, reorder=0.1, jitter_ms=30.0),
    C(ber=1e-4, rate_bps=200_000.0, queue_bytes=4000),
    C(gemodel=(0.1, 0.3, 0.9, 0.02)),
])
def test_replay_checks_runs_of_every_channel_model(tmp_path, channel):
    """The seeded re-run reproduces models the log's decisions alone could not drive
    (queues, duplicates, bit errors): every record is compared."""
    from foxglove_check import check_file

    path = record(tmp_path / "r.mcap", "nav", "full", channel, episodes=2)
    res = CliRunner().invoke(app, ["replay", str(path), "--json"])
    assert res.exit_code == 0, res.output
    doc = json.loads(res.stdout)
    assert all(e["match"] for e in doc["episodes"]) and len(doc["episodes"]) == 2
    assert all(e["compared"]["tx"] == 200 for e in doc["episodes"])
    check_file(path)  # the channel settings still decode in Foxglove


def test_a_timing_flagged_realtime_episode_is_explained_not_excused() -> None:
    """A realtime episode the run flagged for timing may differ in its scores only: replay
    still fails it (exit 1) but says the host changed it; any record difference, or no
    flag, is never explained away."""
    from agentcomm.record.verify import Difference, EpisodeCheck

    def check(flagged: bool, recorded: float, diffs=()) -> EpisodeCheck:
        return EpisodeCheck(0, 42, "clean", "full", "trace", {"tx": 200}, list(diffs),
                            {"performance": recorded}, {"performance": 45.0},
                            timing_flagged=flagged)

    assert check(True, 40.0).host_changed and not check(True, 40.0).ok
    assert not check(False, 40.0).host_changed          # unflagged: a plain mismatch
    assert not check(True, 45.0).host_changed and check(True, 45.0).ok
    diff = Difference(0, "/agentcomm/rx", {"step": 3}, {"delivered": 1}, None)
    assert not check(True, 40.0, [diff]).host_changed    # a record differs: not the host


def test_an_episode_cut_off_is_compared_kind_by_kind_up_to_where_each_ends(tmp_path) -> None:
    """A killed proxy leaves each stream's tail where it stood: a networked run's decisions
    come up to 16 steps at a time after the copies, so they end earlier.  Replay compares each
    kind up to its own last step; one cut for all read the unwritten decisions as missing."""
    from agentcomm.record.reader import Recording
    from agentcomm.record.trace import record_in_process
    from agentcomm.record.verify import verify
    from agentcomm.record.writer import Recorder
    from agentcomm.settings import ChannelSettings
    from agentcomm.tasks import make_task

    def cut(name, last_step=None):
        """Recorder hook ``name`` that drops episode 0 after ``last_step`` (None: all of it)."""
        def hook(self, episode, *a, **k):
            if episode or (last_step is not None and a[0] <= last_step):
                getattr(super(Cut, self), name)(episode, *a, **k)
        return hook

    class Cut(Recorder):
        """Episode 0 as a killed proxy leaves it: copies and truth to step 20, decisions to
        step 10, no end."""

        on_transmit = cut("on_transmit", 20)
        on_deliver = cut("on_deliver", 20)
        on_truth = cut("on_truth", 20)
        on_decisions = cut("on_decisions", 10)
        on_episode_end = cut("on_episode_end")
        on_result = cut("on_result")

    path = tmp_path / "cut.mcap"
    task = make_task("nav")
    with Cut(path, run={"mode": "in-process"}) as rec:
        record_in_process(task, make_method("full"), [ChannelSettings(loss=0.4)] * 2, [42, 43],
                          path, recorder=rec)
    loaded = Recording.load(path)
    ep = loaded.episodes[0]
    assert ep.end is None and max(d["step"] for d in ep.decisions) == 10
    assert max(x["step"] for x in ep.tx) == 20
    checks = {c.episode: c for c in verify(loaded).checks}
    assert checks[0].ok and checks[0].compared["decisions"] > 0, checks[0].first()
    assert checks[1].ok and checks[1].scores_match


def test_an_episode_whose_result_was_not_recorded_is_not_a_mismatch(tmp_path) -> None:
    """A run killed after the proxy wrote an episode's end (its load) but before the result
    (its scores) came: replay has nothing to compare that episode with (match None), and the
    other episodes are still compared."""
    from agentcomm.record.trace import record_in_process
    from agentcomm.record.writer import Recorder

    class NoResult(Recorder):
        """Episode 0's end as the proxy writes it (its load; the scores would follow in the
        environment's result, which never comes)."""

        def on_episode_end(self, episode, data=None, load=None):
            if episode:
                super().on_episode_end(episode, data, load)
            else:
                super().on_episode_end(episode, load if load is not None else {})

        def on_result(self, episode, *a, **k):
            if episode:
                super().on_result(episode, *a, **k)

    path = tmp_path / "cut.mcap"
    with NoResult(path, run={"mode": "in-process"}) as rec:
        record_in_process(make_task("nav"), make_method("full"), [C(loss=0.4)] * 2, [42, 43],
                          path, recorder=rec)
    loaded = Recording.load(path)
    assert loaded.episodes[0].end is not None and not loaded.episodes[0].end.get("scores")
    result = replay(loaded)
    assert [(o.episode, o.match) for o in result.outcomes] == [(0, None), (1, True)]
    assert not result.mismatches
