"""The world as a scene: a foxglove.SceneUpdate per step that agrees with the recorded truth
and channel decisions, failure tags as foxglove.Log, and the shipped Foxglove layout."""

from __future__ import annotations

import json
import re
from pathlib import Path

import pytest
from foxglove_check import check_file
from recordings import record

from agentcomm.record import schemas as S
from agentcomm.record.analyze import analyze, write_tags
from agentcomm.record.reader import Recording, messages
from agentcomm.record.scene import OUTCOMES, recorded_outcomes
from agentcomm.settings import ChannelSettings as C

LAYOUT = Path(__file__).parents[2] / "docs" / "foxglove-layout.json"


def _scenes(path):
    return [(m.log_time, m.json()) for m in messages(path, {S.TOPIC_SCENE})]


def _entity(update, eid):
    return next(e for e in update["entities"] if e["id"] == eid)


@pytest.mark.parametrize(("task", "method", "channel", "expect"), [
    ("nav", "full", C(loss=0.5, latency_ms=80.0, bandwidth=0.5), {"dropped", "delivered",
                                                                  "in-flight"}),
    ("search", "full", C(stale_steps=3, budget=0.5), {"stale", "truncated"}),
    ("cp", "full", C(conflict=0.1, loss=0.3), {"corrupted", "dropped"}),
])
def test_scene_links_are_what_the_channel_did(tmp_path, task, method, channel, expect):
    path = record(tmp_path / "r.mcap", task, method, channel, episodes=2)
    rec = Recording.load(path)
    scenes = dict(_scenes(path))  # in-process episodes have distinct (emulated) times
    assert len(scenes) == sum(len(e.truth) for e in rec.episodes.values())
    seen = set()
    for ep in rec.episodes.values():
        want = recorded_outcomes(ep.tx, ep.rx)
        for row in ep.truth:
            upd = scenes[ep.truth_ns[row["step"]]]
            links = _entity(upd, "links")
            got = {tuple(int(v) for v in kv["key"].split(":")): kv["value"]
                   for kv in links["metadata"]}
            exp = want.get(row["step"], {})
            assert ({k: v for k, v in got.items() if v != "idle"}
                    == {k: v for k, v in exp.items() if v != "idle"})
            seen |= set(got.values())
            # every link's line has its outcome's colour
            assert {ln["color"]["r"] for ln in links["lines"]} <= {
                c[0] for c in __import__("agentcomm.record.scene", fromlist=["COLOURS"]
                                         ).COLOURS.values()}
            if "pos" in row:
                for k, (r, c) in enumerate(row["pos"]):
                    sp = _entity(upd, f"agent{k}")["spheres"][0]["pose"]["position"]
                    assert (sp["x"], sp["y"]) == (c + 0.5, 20 - r - 0.5)
    assert expect <= seen <= set(OUTCOMES)


def test_search_scene_shows_the_targets_found(tmp_path):
    path = record(tmp_path / "r.mcap", "search", "full", C(loss=0.2), episodes=2)
    rec = Recording.load(path)
    by_ep: dict[int, dict] = {}
    for _, upd in _scenes(path):
        t = _entity(upd, "targets")
        ep = int(re.search(r"episode (\d+)", _entity(upd, "grid")["texts"][0]["text"])[1])
        by_ep[ep] = t
    for eid, ep in rec.episodes.items():
        cubes = by_ep[eid]["cubes"]
        found = sum(c["color"]["b"] == 0.0 for c in cubes)  # gold = found
        assert len(cubes) == 20
        assert 100.0 * found / 20 == ep.end["scores"]["performance"]


def test_cp_scene_shows_objects_team_and_detections(tmp_path):
    path = record(tmp_path / "r.mcap", "cp", "full", C(loss=0.3), episodes=1)
    rec = Recording.load(path)
    for (_, upd), row in zip(_scenes(path), rec.episodes[0].truth, strict=True):
        cp = _entity(upd, "cp")
        assert len(_entity(upd, "objects")["cubes"]) == len(set(row["objects"]))
        assert len(cp["cubes"]) == len(row["team"])
        assert len(cp["spheres"]) == sum(len(d) for d in row["detections"])


def test_failure_tags_are_foxglove_logs_at_their_first_step(tmp_path):
    path = record(tmp_path / "r.mcap", "nav", "full", C(loss=0.8), episodes=3)
    rec = Recording.load(path)
    result = analyze(rec)
    assert result.tags
    out = write_tags(rec, result, tmp_path / "r.tags.mcap")
    counts = check_file(out)
    assert counts[S.TOPIC_LOG] == counts[S.TOPIC_TAGS] == len(result.tags)
    logs = [(m.log_time, m.json()) for m in messages(out, {S.TOPIC_LOG})]
    for tag, (ns, log) in zip(result.tags, logs, strict=True):
        assert ns == rec.episodes[tag.episode].step_ns[tag.first_step]
        assert log["level"] == 3 and log["message"].startswith(tag.kind)
        assert log["name"] == f"episode {tag.episode}"


def _resolve(schema: dict, path: str) -> None:
    node = schema
    for part in re.findall(r"[A-Za-z_]+(?:\[\d+\])?", path):
        name = part.split("[")[0]
        assert name in node["properties"], (path, name)
        node = node["properties"][name]
        if "[" in part:
            assert node["type"] == "array"
            node = node["items"]


def test_the_layout_names_real_topics_and_fields():
    doc = json.loads(LAYOUT.read_text())
    panels = doc["configById"]
    kinds = {k.split("!")[0] for k in panels}
    assert {"3D", "Plot", "RosOut"} <= kinds
    ids = json.dumps(doc["layout"])
    assert all(k in ids for k in panels)  # every configured panel is placed
    schemas = {t: s for t, (_, s) in S.SCHEMAS.items()}
    for k, cfg in panels.items():
        if k.startswith("3D"):
            assert list(cfg["topics"]) == [S.TOPIC_SCENE]
        if k.startswith("RosOut"):
            assert cfg["topicToRender"] == S.TOPIC_LOG
        for p in cfg.get("paths", []):
            topic, _, field = p["value"].partition(".")
            _resolve(schemas[topic], field)


@pytest.mark.parametrize(("task", "channel"), [
    ("nav", C(loss=0.5, latency_ms=80.0, bandwidth=0.5)),
    ("search", C(stale_steps=3, budget=0.5)),
    ("cp", C(conflict=0.1, loss=0.3)),
])
def test_scene_json_is_the_scene_update_byte_for_byte(tmp_path, task, channel):
    """The recorder's fast encoding (cached fragments, templates filled per step) writes the
    same bytes as encoding the full SceneUpdate, for every frame of real episodes."""
    from agentcomm.record.scene import recorded_frames, scene_json, scene_update

    path = record(tmp_path / "r.mcap", task, "full", channel, episodes=2)
    rec = Recording.load(path, wire=True)
    checked = handed = 0
    for episode in rec.episodes:
        cache: dict = {}
        for i, frame in enumerate(recorded_frames(rec, episode)):
            ns = 1_700_000_000_123_456_789 + 40_000_000 * i
            want = json.dumps(scene_update(frame, ns), separators=(",", ":")).encode()
            assert scene_json(frame, ns, cache) == want
            checked += 1
            handed += bool(frame.handed)
    assert checked > 20
    assert task == "cp" or handed  # the directive cylinders were among the frames checked
