"""analyze --plot: a timeline PNG per episode (a row per link, progress, tags) and its scene."""

from __future__ import annotations

import json

from recordings import record
from typer.testing import CliRunner

from agentcomm.cli import app
from agentcomm.record.reader import Recording
from agentcomm.record.timeline import link_timeline

runner = CliRunner()
PNG = b"\x89PNG\r\n\x1a\n"


def _png_size(path):
    data = path.read_bytes()
    assert data[:8] == PNG
    return int.from_bytes(data[16:20], "big"), int.from_bytes(data[20:24], "big")


def test_plot_writes_a_timeline_and_a_scene_per_episode(tmp_path):
    from agentcomm.settings import ChannelSettings as C

    path = record(tmp_path / "r.mcap", "nav", "full", C(loss=0.6, latency_ms=80.0), episodes=2)
    res = runner.invoke(app, ["analyze", str(path), "--plot", "--json", "--no-tags-file"])
    assert res.exit_code == 0, res.output
    plots = sorted(json.loads(res.stdout)["plots"])
    names = [p.rsplit("/", 1)[1] for p in plots]
    assert [n for n in names if "scene" not in n] == ["episode-0000.png", "episode-0001.png"]
    assert sum("scene-step" in n for n in names) == 2
    w, h = _png_size(tmp_path / "r.plots" / "episode-0000.png")
    assert w >= 800 and h >= 400
    # a CP timeline has a row per link: 12 of them, so it is taller
    cp = record(tmp_path / "cp.mcap", "cp", "full", C(loss=0.3), episodes=1)
    res = runner.invoke(app, ["analyze", str(cp), "--plot", "--plot-dir", str(tmp_path / "p"),
                              "--no-tags-file"])
    assert res.exit_code == 0, res.output
    assert _png_size(tmp_path / "p" / "episode-0000.png")[1] > h


def test_link_rows_say_what_the_records_say(tmp_path):
    from agentcomm.settings import ChannelSettings as C

    path = record(tmp_path / "r.mcap", "nav", "full", C(loss=0.5, latency_ms=40.0,
                                                        stale_steps=2), episodes=1)
    ep = Recording.load(path).episodes[0]
    lanes = link_timeline(ep)
    assert set(lanes) == {f"coordinator:agent{k}" for k in range(4)}
    seen = set()
    for x in ep.rx:
        o = lanes[x["link"]][x["step"]]
        seen.add(o)
        if x["event"] == "stale" or x["event"] == "discarded":
            assert o == "stale"
        elif x["event"] == "delivered":
            assert o == ("late" if x["age"] > 0 else "delivered")
    for x in ep.tx:
        if x["event"] == "dropped" and not any(
                r["step"] == x["step"] and r["link"] == x["link"] for r in ep.rx):
            assert lanes[x["link"]][x["step"]] == "dropped"
    assert {"late", "stale"} <= seen


def test_plot_option_errors(tmp_path, nav_loss):
    res = runner.invoke(app, ["analyze", str(nav_loss), "--plot-dir", str(tmp_path)])
    assert res.exit_code == 2 and "add --plot" in res.output
    res = runner.invoke(app, ["analyze", str(nav_loss), "--plot", "--plot-episode", "99",
                              "--plot-dir", str(tmp_path), "--no-tags-file"])
    assert res.exit_code == 2 and "no such episode" in res.output
