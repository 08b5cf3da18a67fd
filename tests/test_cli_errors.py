"""Everyday mistakes: each is one line on stderr naming the fix, exit status 2, and nothing is
lost or left behind (issue 15).  One test per case."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest
from recordings import record
from typer.testing import CliRunner

from agentcomm.cli import app
from agentcomm.settings import ChannelSettings

ROOT = Path(__file__).resolve().parents[1]
SMALL = ["bench", "--task", "nav", "--method", "full", "--episodes", "2"]


def invoke(args):
    return CliRunner().invoke(app, args)


def flat(text: str) -> str:
    return " ".join(text.split())


def one_error_line(stderr: str) -> str:
    """The one ``error:`` line (long lines wrap in the console: join them back)."""
    text = flat(stderr)
    assert text.count("error:") == 1, stderr
    assert "Traceback" not in stderr, stderr
    return text


def run_cli(args, *, cwd=ROOT, env=None, **kw):
    env = {**os.environ, "PYTHONPATH": str(ROOT), "COLUMNS": "200", **(env or {})}
    return subprocess.run([sys.executable, "-m", "agentcomm.cli", *args], capture_output=True,
                          text=True, env=env, cwd=cwd, timeout=120, **kw)


@pytest.fixture(scope="module")
def recording(tmp_path_factory):
    return record(tmp_path_factory.mktemp("rec") / "nav.mcap", "nav", "full",
                  ChannelSettings(loss=0.5), episodes=2)


@pytest.fixture
def readonly_dir(tmp_path):
    """A directory nobody can write, holding ``nav.mcap`` if asked: mode 555, or for root
    (whom permission bits do not stop) a read-only bind mount."""
    src = tmp_path / "src"
    src.mkdir()
    if os.geteuid() != 0:
        src.chmod(0o555)
        yield src
        src.chmod(0o755)
        return
    ro = tmp_path / "ro"
    ro.mkdir()
    for cmd in (["mount", "--bind", str(src), str(ro)],
                ["mount", "-o", "remount,ro,bind", str(ro)]):
        r = subprocess.run(cmd, capture_output=True, text=True)
        if r.returncode != 0:
            subprocess.run(["umount", str(ro)], capture_output=True)
            pytest.skip(f"root cannot make a read-only directory here ({' '.join(cmd)}: "
                        f"{r.stderr.strip()})")
    try:
        yield ro
    finally:
        subprocess.run(["umount", str(ro)], capture_output=True)


# --- output paths, checked before any work starts ---

def test_bench_out_that_is_a_file(tmp_path):
    f = tmp_path / "results"
    f.write_text("not a directory")
    r = invoke([*SMALL, "--out", str(f)])
    assert r.exit_code == 2
    assert f"--out {f} is a file, not a directory" in one_error_line(r.stderr)
    assert r.stdout == ""  # refused before running: no table
    assert f.read_text() == "not a directory"


def test_bench_out_under_a_file(tmp_path):
    f = tmp_path / "afile"
    f.write_text("x")
    r = invoke([*SMALL, "--out", str(f / "sub" / "dir")])
    assert r.exit_code == 2
    assert f"its parent {f} is a file, not a directory" in one_error_line(r.stderr)
    assert r.stdout == ""


def test_bench_out_in_a_read_only_directory(readonly_dir):
    r = invoke([*SMALL, "--out", str(readonly_dir / "res")])
    assert r.exit_code == 2, r.output
    assert f"--out {readonly_dir / 'res'} (its existing parent {readonly_dir}) is read-only" \
        in one_error_line(r.stderr)
    assert r.stdout == ""


def test_bench_out_that_is_a_read_only_directory(readonly_dir):
    r = invoke([*SMALL, "--out", str(readonly_dir)])
    assert r.exit_code == 2, r.output
    assert f"--out {readonly_dir} is read-only" in one_error_line(r.stderr)


def test_a_failure_while_writing_at_the_end_still_prints_the_results(tmp_path, monkeypatch):
    import agentcomm.cli.bench as cli_bench

    def full_disk(*_a, **_k):
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(cli_bench, "write_results", full_disk)
    r = invoke([*SMALL, "--loss", "0.5", "--out", str(tmp_path / "res")])
    assert r.exit_code == 1
    assert "No space left on device" in flat(r.stderr)
    assert "the results are printed above" in flat(r.stderr)
    assert "loss=0.5" in r.stdout and "full" in r.stdout  # the table is there
    assert not (tmp_path / "res").exists()  # and nothing was saved anywhere else


def test_analyze_in_a_read_only_directory(readonly_dir, recording):
    src = readonly_dir.parent / "src"
    if src != readonly_dir:  # the bind mount shows what src holds
        (src / "nav.mcap").write_bytes(recording.read_bytes())
    else:
        src.chmod(0o755)
        (src / "nav.mcap").write_bytes(recording.read_bytes())
        src.chmod(0o555)
    r = invoke(["analyze", str(readonly_dir / "nav.mcap")])
    assert r.exit_code == 2, r.output
    line = one_error_line(r.stderr)
    assert f"{readonly_dir / 'nav.tags.mcap'}" in line and "is read-only" in line
    assert "--no-tags-file" in line
    assert sorted(p.name for p in readonly_dir.iterdir()) == ["nav.mcap"]


def test_up_record_path_under_a_file(tmp_path):
    f = tmp_path / "afile"
    f.write_text("x")
    r = invoke(["up", "--task", "nav", "--episodes", "1", "--record", str(f / "run.mcap")])
    assert r.exit_code == 2
    assert f"its parent {f} is a file" in one_error_line(r.stderr)


# --- recover leaves nothing behind ---

def test_recover_of_a_missing_file_leaves_no_temporary(tmp_path):
    r = invoke(["recover", str(tmp_path / "nope.mcap")])
    assert r.exit_code == 2
    assert "does not exist" in one_error_line(r.stderr)
    assert list(tmp_path.iterdir()) == []


def test_recover_of_a_file_that_is_not_mcap_leaves_no_temporary(tmp_path):
    bad = tmp_path / "bad.mcap"
    bad.write_bytes(b"this is not an mcap file at all" * 10)
    r = invoke(["recover", str(bad)])
    assert r.exit_code == 2, r.output
    one_error_line(r.stderr)
    assert [p.name for p in tmp_path.iterdir()] == ["bad.mcap"]


def test_recover_library_removes_its_temporary_on_any_error(tmp_path, monkeypatch, recording):
    import agentcomm.record.recover as rec_mod

    def boom(*_a, **_k):
        raise KeyboardInterrupt

    monkeypatch.setattr(rec_mod, "scan", boom)
    with pytest.raises(KeyboardInterrupt):
        rec_mod.recover(recording, tmp_path / "out.mcap")
    assert list(tmp_path.iterdir()) == []


# --- silently accepted before ---

def test_burst_without_loss():
    r = invoke([*SMALL, "--burst", "0.5"])
    assert r.exit_code == 2
    assert "--burst 0.5 shapes the loss of --loss, which is 0: give --loss too" in \
        one_error_line(r.stderr)


def test_burst_with_a_swept_loss_is_fine():
    r = invoke([*SMALL, "--burst", "0.5", "--sweep", "loss", "--episodes", "1"])
    assert r.exit_code == 0, r.output


def test_inspect_negative_limit(recording):
    r = invoke(["inspect", str(recording), "--limit", "-1"])
    assert r.exit_code == 2
    assert "--limit -1 must be at least 1" in one_error_line(r.stderr)


def test_inspect_ndjson_honours_the_limit(recording):
    r = invoke(["inspect", str(recording), "--format", "ndjson", "--limit", "3"])
    assert r.exit_code == 0, r.output
    assert len(r.stdout.splitlines()) == 3


def test_info_on_an_mcap_file_another_program_wrote(tmp_path):
    from mcap.writer import Writer
    path = tmp_path / "other.mcap"
    with open(path, "wb") as f:
        w = Writer(f)
        w.start(profile="", library="someone else")
        sid = w.register_schema("x", "jsonschema", b"{}")
        cid = w.register_channel("/camera", "json", sid)
        w.add_message(cid, 1, b"{}", 1)
        w.finish()
    r = invoke(["info", str(path)])
    assert r.exit_code == 2
    assert f"{path} was not recorded by agentcomm" in one_error_line(r.stderr)


def test_agent_timeout_without_an_environment(tmp_path):
    # --insecure: a role started by hand needs a run key or an explicit --insecure (issue 10);
    # this test is about the wait for an environment, not about keys.
    r = run_cli(["agent", "--id", "0", "--timeout", "3", "--run", f"lonely{os.getpid()}",
                 "--insecure"], cwd=tmp_path)
    assert r.returncode == 1, r.stderr
    assert "timed out after 3 s waiting for an environment" in one_error_line(r.stderr)


def test_up_connect_to_a_malformed_endpoint():
    r = invoke(["up", "--connect", "notanendpoint", "--episodes", "1"])
    assert r.exit_code == 2
    assert "endpoint 'notanendpoint' must look like PROTO/ADDRESS:PORT" in \
        one_error_line(r.stderr)


def test_replay_with_an_unknown_method_says_so_once(recording):
    r = invoke(["replay", str(recording), "--method", "bogus"])
    assert r.exit_code == 2
    assert "unknown method 'bogus'" in one_error_line(r.stderr)


# --- a user's method that raises ---

@pytest.mark.parametrize("cls,phase,what", [
    ("RaisesInInit", "__init__", "RuntimeError: the weights file is missing"),
    ("RaisesInEncode", "encode", "ZeroDivisionError: division by zero in my encoder"),
])
def test_a_user_method_that_raises_is_one_line(cls, phase, what):
    spec = f"tests.fixtures.raising:{cls}"
    r = run_cli(["bench", "--task", "nav", "--method", spec, "--episodes", "1"])
    assert r.returncode == 2
    line = one_error_line(r.stderr)
    assert f"method {spec} raised in {phase}: {what}" in line
    assert "--debug shows the traceback" in line


def test_debug_shows_the_traceback_of_a_user_method():
    spec = "tests.fixtures.raising:RaisesInEncode"
    r = run_cli(["bench", "--task", "nav", "--method", spec, "--episodes", "1", "--debug"])
    assert r.returncode == 2
    assert "Traceback" in r.stderr and "raising.py" in r.stderr
    assert f"method {spec} raised in encode" in flat(r.stderr)


def test_report_into_a_file_is_refused_before_any_work(tmp_path):
    res = tmp_path / "res"
    assert invoke([*SMALL, "--out", str(res)]).exit_code == 0
    f = tmp_path / "afile"
    f.write_text("x")
    r = invoke(["report", str(res), "--out", str(f), "--no-failures"])
    assert r.exit_code == 2
    assert f"report directory (--out) {f} is a file" in one_error_line(r.stderr)


def test_paper_under_a_file_is_refused_before_any_work(tmp_path):
    f = tmp_path / "afile"
    f.write_text("x")
    r = invoke(["paper", "--out", str(f / "paper"), "--episodes", "2"])
    assert r.exit_code == 2
    assert f"its parent {f} is a file" in one_error_line(r.stderr)


def test_ctl_set_names_a_bad_value_before_looking_for_the_run(tmp_path, monkeypatch) -> None:
    # No run is going: the bad value is still what the user must fix, so it is what is said.
    monkeypatch.setenv("XDG_RUNTIME_DIR", str(tmp_path))
    r = invoke(["ctl", "--run", "nobody", "set", "--loss", "7"])
    assert r.exit_code == 2, r.output
    assert "--loss" in one_error_line(r.stderr) and "out of range" in r.stderr
    # A value valid only beside the run's own settings is the proxy's to judge: here the
    # missing run is what is said.
    r = invoke(["ctl", "--run", "nobody", "set", "--burst", "0.5"])
    assert r.exit_code == 2, r.output
    assert "nobody" in one_error_line(r.stderr) and "out of range" not in r.stderr


@pytest.mark.parametrize(("args", "message"), [
    (["--shards", "0", "--no-record"], "--shards 0 must be between 1 and 16"),
    (["--shards", "2"], "add --no-record, or drop --shards"),
    (["--shards", "2", "--live"], "drop --live, or drop --shards"),
    (["--shards", "2", "--no-record", "--connect", "tcp/127.0.0.1:7447"],
     "drop --listen/--connect/--roles, or drop --shards"),
    (["--shards", "2", "--no-record", "--roles", "env,proxy"],
     "drop --listen/--connect/--roles, or drop --shards"),
    (["--shards", "2", "--no-record", "--run", "r" * 63], "give a shorter --run"),
])
def test_up_shards_it_cannot_run(args, message, tmp_path, monkeypatch):
    """``up --shards K`` refuses what K pipelines cannot do, before any process starts (and
    writes no recording: the working directory stays empty)."""
    monkeypatch.chdir(tmp_path)
    r = invoke(["up", "--task", "nav", "--episodes", "1", *args])
    assert r.exit_code == 2, r.output
    assert message in one_error_line(r.stderr)
    assert list(tmp_path.iterdir()) == []


@pytest.mark.parametrize(("args", "cores", "shards", "concurrency"), [
    (["--episodes", "500", "--no-record"], 2, 2, 64),     # 1 000 episodes: one per core
    (["--episodes", "500", "--no-record"], 1, 1, 64),     # one core: nothing to fill
    (["--episodes", "500", "--no-record"], 64, 8, 64),    # at most 8 pipelines
    (["--episodes", "499", "--no-record"], 2, 1, 16),     # 998: start-up would eat the gain
    (["--episodes", "500"], 2, 1, 64),                    # a recording is one file
    (["--episodes", "500", "--no-record", "--clock", "realtime"], 2, 1, 16),  # host timing
    (["--episodes", "500", "--no-record", "--run", "r" * 63], 2, 1, 64),  # no room for -1
    (["--episodes", "500", "--no-record", "--shards", "1", "--concurrency", "5"], 2, 1, 5),
    (["--episodes", "5", "--no-record", "--shards", "3"], 2, 3, 16),
])
def test_up_auto_pipelines_and_batch_only_for_long_runs(args, cores, shards, concurrency,
                                                        tmp_path, monkeypatch):
    """``up`` without ``--shards`` or ``--concurrency`` (auto): one pipeline per usable core
    only where K pipelines give the user what one would (lockstep, no recording, every role
    here) and enough episodes to pay back a pipeline's start-up; 64 episodes in flight for a
    long lockstep run, else 16.  What the user gives is kept."""
    import agentcomm.roles.supervisor as supervisor
    from agentcomm.cli import net
    seen = []

    def fake_run_up(opts, progress=None):
        seen.append(opts)
        return supervisor.UpOutcome(1, "stopped by the test before any process")

    monkeypatch.setattr(supervisor, "run_up", fake_run_up)
    monkeypatch.setattr(net, "usable_cores", lambda: cores)
    monkeypatch.chdir(tmp_path)
    r = invoke(["up", "--task", "nav", "--method", "full", "--loss", "0.5", *args])
    assert r.exit_code == 1 and "stopped by the test" in r.stderr, r.output
    assert [(o.shards, o.concurrency) for o in seen] == [(shards, concurrency)]


@pytest.mark.parametrize(("args", "message"), [
    (["--shards", "two"], "--shards 'two': give auto or a number of pipelines"),
    (["--concurrency", "many"], "--concurrency 'many': give auto or a number"),
    (["--concurrency", "0"], "--concurrency 0 must be at least 1"),
])
def test_up_refuses_a_bad_shards_or_concurrency(args, message, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    r = invoke(["up", "--task", "nav", "--episodes", "1", "--no-record", *args])
    assert r.exit_code == 2, r.output
    assert message in one_error_line(r.stderr)
