"""recover: unfinished and truncated files give back every complete chunk; a recorder or a
proxy killed with SIGKILL leaves a file that recovers."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from mcap.reader import make_reader
from typer.testing import CliRunner

from agentcomm.cli import app
from agentcomm.record.reader import Recording, ScanStatus, has_footer, messages, scan
from agentcomm.record.recover import recover
from agentcomm.settings import ChannelSettings as C


def _chunk_ends(path: Path) -> list[int]:
    """File offsets just past each chunk's message indexes (where a writer's flush ends)."""
    with open(path, "rb") as f:
        summary = make_reader(f).get_summary()
    return [ci.chunk_start_offset + ci.chunk_length + ci.message_index_length
            for ci in sorted(summary.chunk_indexes, key=lambda c: c.chunk_start_offset)]


@pytest.fixture(scope="module")
def many_chunks(tmp_path_factory):
    """A recording with several chunks (small chunk size)."""
    from agentcomm.methods import make_method
    from agentcomm.record.trace import EmulatedClock, record_in_process
    from agentcomm.record.writer import Recorder
    from agentcomm.tasks import make_task

    path = tmp_path_factory.mktemp("rc") / "many.mcap"
    clock = EmulatedClock()
    for i in range(6):
        clock.add(i, 50, 40.0)
    rec = Recorder(path, chunk_size=64 * 1024, clock=clock)
    record_in_process(make_task("nav"), make_method("full"), [C(loss=0.4)] * 6, range(42, 48),
                      path, recorder=rec)
    rec.close()
    return path


@pytest.mark.parametrize("cut", ["mid-chunk", "at-chunk-end", "no-footer"])
def test_truncated_file_recovers_every_complete_chunk(tmp_path, many_chunks, cut):
    ends = _chunk_ends(many_chunks)
    assert len(ends) >= 4
    data = many_chunks.read_bytes()
    keep = {"mid-chunk": (ends[2] + ends[3]) // 2, "at-chunk-end": ends[2],
            "no-footer": len(data) - 40}[cut]
    bad = tmp_path / "cut.mcap"
    bad.write_bytes(data[:keep])
    status = ScanStatus()
    n_read = sum(1 for _ in messages(bad, status=status))
    assert not status.finished and status.stopped
    res = recover(bad, tmp_path / "fixed.mcap")
    assert has_footer(res.output)
    with open(res.output, "rb") as f:
        r = make_reader(f)
        assert r.get_summary().statistics.message_count == res.messages == n_read
        assert len(list(r.iter_messages())) == n_read
    want_chunks = {"mid-chunk": 3, "at-chunk-end": 3, "no-footer": len(ends)}[cut]
    assert res.status.chunks == want_chunks
    full = sum(1 for _ in messages(many_chunks))
    if cut == "no-footer":
        assert n_read == full  # only the summary was lost
    # The recovered file is a recording like any other.
    assert Recording.load(res.output).status.finished


def _per_chunk(path: Path) -> dict[int, int]:
    """Messages per chunk offset."""
    from mcap.records import Message

    from agentcomm.record.walk import walk
    out: dict[int, int] = {}
    for pos, r in walk(path):
        if isinstance(r, Message):
            out[pos] = out.get(pos, 0) + 1
    return out


def _chunks(path: Path):
    with open(path, "rb") as f:
        return sorted(make_reader(f).get_summary().chunk_indexes,
                      key=lambda c: c.chunk_start_offset)


@pytest.mark.parametrize("damage", ["zeros", "one-bit", "length-field"])
def test_a_damaged_chunk_is_skipped_and_every_intact_one_kept(tmp_path, many_chunks, damage):
    chunks = _chunks(many_chunks)
    per = _per_chunk(many_chunks)
    victim = chunks[2]
    s, n = victim.chunk_start_offset, victim.chunk_length
    data = bytearray(many_chunks.read_bytes())
    if damage == "zeros":
        data[s + n // 2: s + n // 2 + 64] = bytes(64)
    elif damage == "one-bit":
        data[s + n - 20] ^= 0x10  # one flipped bit in the compressed records
    else:
        data[s + 5] ^= 0x40  # the record's length field: framing lost until the next chunk
    bad = tmp_path / "bad.mcap"
    bad.write_bytes(bytes(data))
    res = recover(bad, tmp_path / "fixed.mcap")
    total = sum(per.values())
    assert res.messages == total - per[s] == sum(1 for _ in messages(res.output))
    assert res.status.chunks == len(chunks) - 1
    (lost,) = res.lost
    assert lost.start == s
    # the range lost ends where the next intact record begins (its message indexes are not
    # data): at most the chunk and its message indexes
    assert s + n <= lost.end <= s + n + victim.message_index_length
    assert Recording.load(res.output).status.finished
    info = CliRunner().invoke(app, ["info", str(bad), "--json"])
    assert info.exit_code == 0
    doc = json.loads(info.stdout)
    assert doc["state"].startswith("DAMAGED") and "killed" not in doc["state"]
    assert doc["lost"] == [[lost.start, lost.end, lost.why]]
    rec = CliRunner().invoke(app, ["recover", str(bad), "-o", str(tmp_path / "r2.mcap")])
    assert rec.exit_code == 0 and f"bytes {s:,}-{lost.end:,}" in " ".join(rec.stderr.split())


def test_info_tells_a_corrupt_index_from_a_killed_recorder(tmp_path, many_chunks):
    import struct

    data = bytearray(many_chunks.read_bytes())
    # the footer's summary_start: its first field, 20 bytes before the closing magic
    summary_start = struct.unpack_from("<Q", data, len(data) - 8 - 20)[0]
    ci = _chunks(many_chunks)[3]
    # find that chunk index record in the summary and flip a byte of its offset
    needle = struct.pack("<QQ", ci.message_start_time, ci.message_end_time) + struct.pack(
        "<Q", ci.chunk_start_offset)
    at = data.index(needle, summary_start)
    data[at + 16] ^= 0x01
    bad = tmp_path / "index.mcap"
    bad.write_bytes(bytes(data))
    runner = CliRunner()
    doc = json.loads(runner.invoke(app, ["info", str(bad), "--json"]).stdout)
    assert doc["state"].startswith("CORRUPT INDEX") and "summary CRC" in doc["state"]
    assert doc["messages"] == sum(_per_chunk(many_chunks).values())  # the data is all there
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(many_chunks.read_bytes()[: _chunk_ends(many_chunks)[2] + 50])
    doc = json.loads(runner.invoke(app, ["info", str(cut), "--json"]).stdout)
    assert doc["state"].startswith("UNFINISHED: the recorder was killed")
    good = json.loads(runner.invoke(app, ["info", str(many_chunks), "--json"]).stdout)
    assert good["state"].startswith("finished (indexed;") and "chunk CRCs verified" in \
        good["state"]


def test_cli_recover_and_info_warning(tmp_path, many_chunks):
    ends = _chunk_ends(many_chunks)
    bad = tmp_path / "killed.mcap"
    bad.write_bytes(many_chunks.read_bytes()[: ends[1] + 100])
    runner = CliRunner()
    res = runner.invoke(app, ["info", str(bad)])
    assert res.exit_code == 0
    text = " ".join(res.output.split())
    assert "unfinished" in text and f"agentcomm recover {bad}" in text
    res = runner.invoke(app, ["recover", str(bad), "--json"])
    assert res.exit_code == 0, res.output
    doc = json.loads(res.stdout)
    out = Path(doc["output"])
    assert out.name == "killed.recovered.mcap" and doc["chunks"] == 2 and not doc["was_finished"]
    res = runner.invoke(app, ["info", str(out)])
    assert res.exit_code == 0 and "unfinished" not in res.output
    res = runner.invoke(app, ["recover", str(bad), "-o", str(bad)])
    assert res.exit_code == 2 and "-o must differ" in res.output


_RECORDER = """
import sys
from agentcomm.methods import make_method
from agentcomm.record.trace import record_in_process
from agentcomm.record.writer import Recorder
from agentcomm.settings import ChannelSettings
from agentcomm.tasks import make_task
rec = Recorder(sys.argv[1])  # wall-clock log times, 1 s flush
print("start", flush=True)
record_in_process(make_task("nav"), make_method("full"), [ChannelSettings(loss=0.5)] * 100000,
                  range(100000), sys.argv[1], batch=1, recorder=rec)
"""


def _flushed(path: Path) -> tuple[int, int | None]:
    """(complete chunks, newest log time in them) of a file being written."""
    if not path.exists() or path.stat().st_size == 0:
        return 0, None
    status = ScanStatus()
    newest = None
    for r in scan(path, status):
        t = getattr(r, "log_time", None)
        if t is not None and (newest is None or t > newest):
            newest = t
    return status.chunks, newest


def test_sigkill_of_a_recorder_loses_nothing_it_had_flushed(tmp_path):
    """A recorder flushes while it runs (new chunks keep appearing, with no close), and after
    SIGKILL the recovered file holds everything seen on disk before the kill.

    How much is lost (at most the flush interval, about a second) is a wall-clock figure:
    benchmarks/recorder_kill_loss.py measures it; it is not asserted here, where a loaded
    host would make it flaky."""
    path = tmp_path / "killed.mcap"
    proc = subprocess.Popen([sys.executable, "-c", _RECORDER, str(path)],
                            stdout=subprocess.PIPE, text=True)
    try:
        assert proc.stdout.readline().strip() == "start"
        # Generous bounds: they are only reached when the recorder does not flush at all.
        deadline = time.monotonic() + 60
        chunks, newest = _flushed(path)
        while chunks < 2 and time.monotonic() < deadline:
            time.sleep(0.1)
            chunks, newest = _flushed(path)
        assert chunks >= 2, "the recorder did not flush chunks while running"
        first = chunks
        while chunks <= first and time.monotonic() < deadline:  # and keeps flushing
            time.sleep(0.1)
            chunks, newest = _flushed(path)
        assert chunks > first, "the recorder stopped flushing"
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert not has_footer(path)
    res = recover(path, tmp_path / "fixed.mcap")
    rec = Recording.load(res.output)
    assert rec.status.finished and res.messages > 0
    assert [e for e in rec.episodes.values() if e.end is not None]
    assert newest is not None and rec.end_ns >= newest  # nothing flushed was lost


def _role_children(pid: int) -> dict[str, int]:
    out = {}
    for p in Path("/proc").iterdir():
        if not p.name.isdigit():
            continue
        try:
            stat = (p / "stat").read_text()
            args = [a.decode() for a in (p / "cmdline").read_bytes().split(b"\0") if a]
        except OSError:
            continue
        if int(stat.rsplit(")", 1)[1].split()[1]) == pid and len(args) >= 3 and args[1] == "-m":
            out[args[2]] = int(p.name)
    return out


@pytest.mark.net
@pytest.mark.slow
def test_sigkill_of_the_proxy_mid_run_recovers(tmp_path):
    """`agentcomm up --record`: SIGKILL the proxy while episodes run; `up` fails, the file is
    unfinished, and recover gives a valid file whose finished episodes replay exactly."""
    path = tmp_path / "up.mcap"
    up = subprocess.Popen(
        [sys.executable, "-m", "agentcomm.cli", "up", "--task", "nav", "--method", "full",
         "--loss", "0.4", "--episodes", "400", "--concurrency", "1", "--timeout", "10",
         "--record", str(path)],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
        env={**os.environ, "COLUMNS": "200"})
    kids: dict[str, int] = {}
    try:
        # Until a complete chunk holds a finished episode with its scores (what the test
        # then needs recovered): a condition, not a time; the bound is only for failures.
        deadline = time.monotonic() + 120
        done_before: list[int] = []
        while time.monotonic() < deadline and up.poll() is None and not done_before:
            if path.exists() and path.stat().st_size > 64:
                partial = Recording.load(path)
                done_before = [e for e, ep in partial.episodes.items()
                               if ep.end is not None and ep.end.get("scores")]
            time.sleep(0.2)
        assert done_before, f"no finished episode written: {up.poll()}"
        kids = _role_children(up.pid)
        assert "channel_proxy" in kids, kids
        os.kill(kids["channel_proxy"], signal.SIGKILL)
        _, err = up.communicate(timeout=30)
    finally:
        if up.poll() is None:
            up.kill()
            up.communicate()
        for pid in kids.values():  # nothing may be left behind; kill by pid if it is
            try:
                os.kill(pid, 0)
            except ProcessLookupError:
                continue
            os.kill(pid, signal.SIGKILL)
    assert up.returncode not in (0, None)
    assert "proxy" in err
    assert not has_footer(path)
    info = CliRunner().invoke(app, ["info", str(path)])
    assert info.exit_code == 0 and "unfinished" in info.output, info.output
    res = recover(path, tmp_path / "fixed.mcap")
    rec = Recording.load(res.output)
    assert rec.status.finished and res.messages > 0
    done = [e for e, ep in rec.episodes.items()
            if ep.end is not None and ep.end.get("scores")]
    assert done, "no finished episode in the recovered chunks"
    res = CliRunner().invoke(app, ["replay", str(res.output), "--json"])
    doc = json.loads(res.stdout)
    # The finished episodes (their scores recorded) must replay exactly.  The episode the
    # kill cut short is not judged here: the recovered chunks hold a prefix of it that may end
    # inside a step (which chunk the kill fell after is a race).
    checked = [e for e in doc["episodes"] if e["episode"] in done]
    bad = [(e["episode"], e["recorded"], e["replayed"]) for e in checked if not e["match"]]
    assert checked and not bad, bad
