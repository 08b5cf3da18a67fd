"""Recording options: topic filter, compression, chunk size, split files read as one set,
no overwrite without --force, and where `up` says it recorded."""

from __future__ import annotations

import json
import os
import subprocess
import sys

import pytest
from mcap.reader import make_reader
from typer.testing import CliRunner

from agentcomm.cli import app
from agentcomm.methods import make_method
from agentcomm.record import schemas as S
from agentcomm.record.options import (
    RecordOptionError,
    RecordOptions,
    parse_size,
    part_path,
    parts_of,
)
from agentcomm.record.reader import Recording
from agentcomm.record.trace import EmulatedClock, record_in_process
from agentcomm.record.writer import Recorder
from agentcomm.settings import ChannelSettings as C
from agentcomm.tasks import make_task

runner = CliRunner()


def _record(path, opts, episodes=3):
    clock = EmulatedClock()
    for i in range(episodes):
        clock.add(i, 50, 40.0)
    rec = Recorder(path, clock=clock, options=opts)
    record_in_process(make_task("nav"), make_method("full"), [C(loss=0.4)] * episodes,
                      range(42, 42 + episodes), path, recorder=rec)
    rec.close()
    return rec


def test_sizes_and_bad_values():
    assert parse_size("1MiB", "--x") == 1 << 20 and parse_size("500k", "--x") == 500_000
    assert parse_size("2000", "--x") == 2000 and parse_size("1.5GB", "--x") == 1_500_000_000
    for bad in ("12q", "", "MiB", "-3"):
        with pytest.raises(RecordOptionError, match="not a size"):
            parse_size(bad, "--chunk-size")
    with pytest.raises(RecordOptionError, match="choose one of zstd, lz4, none"):
        RecordOptions(compression="gzip")
    with pytest.raises(RecordOptionError, match="must start with '/'"):
        RecordOptions(exclude=("agentcomm/scene",))
    with pytest.raises(RecordOptionError, match="below 64 KiB"):
        RecordOptions(split_size=1000)


@pytest.mark.parametrize(("args", "message"), [
    (["--compression", "zip"], "choose one of zstd, lz4, none"),
    (["--chunk-size", "12q"], "--chunk-size '12q' is not a size"),
    (["--record-topics", "channel/tx"], "must start with '/'"),
    (["--split-duration", "0"], "positive number of seconds"),
])
def test_up_refuses_bad_recording_options_before_starting(tmp_path, args, message):
    res = runner.invoke(app, ["up", "--record", str(tmp_path / "r.mcap"), *args])
    assert res.exit_code == 2 and message in " ".join(res.output.split())
    assert not (tmp_path / "r.mcap").exists()


def test_up_refuses_to_overwrite_without_force(tmp_path):
    path = tmp_path / "r.mcap"
    path.write_bytes(b"keep me")
    res = runner.invoke(app, ["up", "--record", str(path)])
    assert res.exit_code == 2 and "--force" in res.output
    assert path.read_bytes() == b"keep me"
    part_path(tmp_path / "s.mcap", 0).write_bytes(b"part")  # a split set counts too
    res = runner.invoke(app, ["up", "--record", str(tmp_path / "s.mcap")])
    assert res.exit_code == 2 and "s.0000.mcap exists" in res.output
    with pytest.raises(FileExistsError):
        Recorder(path, options=RecordOptions())


def test_topic_filter(tmp_path):
    only = Recording.load(_record(tmp_path / "a.mcap", RecordOptions(
        topics=("/agentcomm/channel/*", "/agentcomm/episode"))).path)
    assert set(only.topic_counts) == {S.TOPIC_TX, S.TOPIC_RX, S.TOPIC_EPISODE_START,
                                      S.TOPIC_EPISODE_END}
    rest = Recording.load(_record(tmp_path / "b.mcap", RecordOptions(
        exclude=("/agentcomm/wire", S.TOPIC_SCENE))).path)
    assert not any(t.startswith(S.WIRE_PREFIX) or t == S.TOPIC_SCENE for t in rest.topic_counts)
    assert {S.TOPIC_TX, S.TOPIC_RX, S.TOPIC_TRUTH} <= set(rest.topic_counts)
    # what was kept is what a full recording has
    full = Recording.load(_record(tmp_path / "c.mcap", RecordOptions()).path)
    assert [e.tx for e in only.episodes.values()] == [e.tx for e in full.episodes.values()]
    assert [e.truth for e in rest.episodes.values()] == [e.truth for e in full.episodes.values()]
    res = runner.invoke(app, ["replay", str(tmp_path / "b.mcap")])
    assert res.exit_code == 0, res.output


@pytest.mark.parametrize("compression", ["zstd", "lz4", "none"])
def test_compression_and_chunk_size(tmp_path, compression):
    small = _record(tmp_path / "s.mcap", RecordOptions(compression=compression,
                                                       chunk_size=16 * 1024))
    big = _record(tmp_path / "b.mcap", RecordOptions(compression=compression,
                                                     chunk_size=4 << 20))
    with open(small.path, "rb") as f, open(big.path, "rb") as g:
        cs, cb = make_reader(f).get_summary().chunk_indexes, make_reader(g).get_summary(
            ).chunk_indexes
    want = "" if compression == "none" else compression
    assert {c.compression for c in cs} == {c.compression for c in cb} == {want}
    assert len(cs) > 2 * len(cb)
    assert runner.invoke(app, ["replay", str(small.path)]).exit_code == 0


@pytest.mark.parametrize("how", ["size", "duration"])
def test_split_files_read_as_one_recording(tmp_path, how):
    opts = (RecordOptions(split_size=128 * 1024, chunk_size=32 * 1024) if how == "size"
            else RecordOptions(split_duration=1.5))
    rec = _record(tmp_path / "run.mcap", opts)
    assert len(rec.paths) >= 3 and rec.paths == parts_of(tmp_path / "run.mcap")
    assert not (tmp_path / "run.mcap").exists()
    whole = Recording.load(_record(tmp_path / "one.mcap", RecordOptions()).path)
    for name in ("run.mcap", rec.paths[1].name):  # the set's name, or any part
        got = Recording.load(tmp_path / name)
        assert got.status.finished and f"a set of {len(rec.paths)} files" in got.status.state
        for e, ep in whole.episodes.items():
            g = got.episodes[e]
            assert (g.tx, g.rx, g.truth, g.end) == (ep.tx, ep.rx, ep.truth, ep.end)
        res = runner.invoke(app, ["replay", str(tmp_path / name), "--json"])
        assert res.exit_code == 0, res.output
        assert all(x["match"] for x in json.loads(res.stdout)["episodes"])
        res = runner.invoke(app, ["info", str(tmp_path / name), "--json"])
        doc = json.loads(res.stdout)
        assert doc["messages"] == sum(whole.topic_counts.values())


@pytest.mark.net
def test_up_passes_the_options_to_the_proxy_and_reports_the_files(tmp_path):
    proc = subprocess.run(
        [sys.executable, "-m", "agentcomm.cli", "up", "--task", "nav", "--method", "full",
         "--episodes", "2", "--loss", "0.4", "--record", "runs/x.mcap", "--split-size", "100k",
         "--record-exclude", "/agentcomm/scene", "--compression", "lz4", "--json"],
        capture_output=True, text=True, timeout=180, cwd=tmp_path,
        env={**os.environ, "COLUMNS": "200"})
    assert proc.returncode == 0, proc.stderr[-2000:]
    doc = json.loads(proc.stdout)["recording"]
    files = [tmp_path / f for f in doc["files"]]
    assert doc["path"] == "runs/x.mcap" and len(files) >= 2
    assert files == parts_of(tmp_path / "runs" / "x.mcap")
    rec = Recording.load(tmp_path / "runs" / "x.mcap")
    assert rec.status.finished and len(rec.episodes) == 4
    assert S.TOPIC_SCENE not in rec.topic_counts
    with open(files[0], "rb") as f:
        assert {c.compression for c in make_reader(f).get_summary().chunk_indexes} == {"lz4"}
    res = runner.invoke(app, ["replay", str(tmp_path / "runs" / "x.mcap")])
    assert res.exit_code == 0, res.output
    # without --json: the path is printed before the run and the files after it
    proc = subprocess.run(
        [sys.executable, "-m", "agentcomm.cli", "up", "--task", "nav", "--method", "full",
         "--episodes", "1"],
        capture_output=True, text=True, timeout=180, cwd=tmp_path,
        env={**os.environ, "COLUMNS": "200"})
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert "recording runs/r" in proc.stderr and "docs/foxglove.md" in proc.stderr
