"""``agentcomm up`` as a user meets it (issue 15): what it prints, what it leaves behind, and
how it ends on a failure or a signal.  Small runs; every wait has a generous deadline."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
pytestmark = [pytest.mark.net]


def flat(text: str) -> str:
    return " ".join(text.split())


def start_up(args, tmp_path, **kw):
    """``agentcomm up`` in a fresh process whose temporary directory is ``tmp_path/tmp``."""
    tmp = tmp_path / "tmp"
    tmp.mkdir(exist_ok=True)
    env = {**os.environ, "PYTHONPATH": str(ROOT), "COLUMNS": "200", "TMPDIR": str(tmp)}
    return subprocess.Popen([sys.executable, "-m", "agentcomm.cli", "up", *args],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            env=env, cwd=tmp_path, start_new_session=True, **kw), tmp


def finish(proc, timeout=120):
    try:
        out, err = proc.communicate(timeout=timeout)
    except subprocess.TimeoutExpired:
        os.killpg(proc.pid, signal.SIGKILL)
        raise
    return proc.returncode, out, err


def wait_for(condition, what: str, timeout: float = 60.0) -> None:
    deadline = time.monotonic() + timeout
    while not condition():
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out after {timeout} s waiting for {what}")
        time.sleep(0.05)


def test_a_successful_run_explains_itself_and_leaves_no_log_directory(tmp_path):
    proc, tmp = start_up(["--task", "nav", "--method", "full", "--episodes", "2",
                          "--loss", "0.5", "--run", "ok1"], tmp_path)
    code, out, err = finish(proc)
    assert code == 0, err
    text = flat(out)
    assert "% of waypoints reached" in text and "NPD = how much of the clean score" in text
    assert "recording: runs/ok1.mcap" in text
    assert "next: agentcomm analyze runs/ok1.mcap" in text
    assert (tmp_path / "runs" / "ok1.mcap").exists()
    assert list(tmp.iterdir()) == []  # the log directory went with the success


@pytest.mark.parametrize("debug", [False, True])
def test_a_failed_run_keeps_its_logs_and_says_where(tmp_path, debug):
    spec = "tests.fixtures.raising:RaisesInEncode"
    proc, tmp = start_up(["--task", "nav", "--method", spec, "--episodes", "1",
                          "--no-record", *(["--debug"] if debug else [])], tmp_path)
    code, out, err = finish(proc)
    assert code == 1 and out == ""
    text = flat(err)
    assert f"method {spec} raised in encode: ZeroDivisionError" in text
    kept = [p for p in tmp.iterdir()]
    assert len(kept) == 1 and f"the roles' logs are kept in {kept[0]}" in text
    logs = "".join(p.read_text() for p in kept[0].iterdir())
    assert "raised in encode" in logs
    assert ("Traceback" in logs) == debug  # the traceback only with --debug


@pytest.mark.parametrize("shards", [["--shards", "1"], []], ids=["one-pipeline", "auto"])
def test_sigterm_ends_up_with_143_and_one_line(tmp_path, shards):
    """3 000 episodes without a recording: by default (``--shards auto``) one pipeline per
    core, so on a machine of 2 or more cores this also ends several pipelines at once."""
    proc, tmp = start_up(["--task", "nav", "--method", "full", "--episodes", "3000",
                          "--concurrency", "2", "--no-record", *shards], tmp_path)

    def running() -> bool:  # every role has said it is up: the run is under way
        # TMPDIR also holds short-lived files of other code, and entries can vanish between
        # listing and reading: look only at log directories (one per pipeline below the
        # run's when it has several), and treat a race as "not yet".
        try:
            env_log = [p for d in tmp.iterdir() if d.is_dir() for p in d.rglob("env*")
                       if p.is_file()]
            return bool(env_log) and "running" in env_log[0].read_text()
        except OSError:
            return False

    wait_for(running, "the environment to start running episodes")
    proc.send_signal(signal.SIGTERM)
    code, _, err = finish(proc)
    assert code == 143, err
    assert "interrupted (SIGTERM)" in flat(err) and "Traceback" not in err
    assert flat(err).count("error:") == 1
    if not shards and len(os.sched_getaffinity(0)) >= 2:  # auto split it: the line says where
        assert "shard " in flat(err), err


def _loaded(pid: int, library: str) -> bool:
    try:
        return library in Path(f"/proc/{pid}/maps").read_text()
    except OSError:
        return False


@pytest.mark.parametrize("library", ["_multiarray_umath", "zenoh"])
def test_sigint_while_up_starts_is_not_a_traceback(tmp_path, library):
    """Ctrl-C in the first moments: while the command modules import (numpy loading) or
    the Zenoh session opens.  Status 130, one line, no traceback."""
    if not Path("/proc/self/maps").exists():
        pytest.skip("needs /proc/<pid>/maps to see how far the process got")
    proc, _ = start_up(["--task", "nav", "--method", "full", "--episodes", "50",
                        "--no-record"], tmp_path)
    wait_for(lambda: _loaded(proc.pid, library) or proc.poll() is not None,
             f"up to load {library}")
    proc.send_signal(signal.SIGINT)
    code, _, err = finish(proc)
    assert code == 130, (code, err)
    assert "Traceback" not in err, err
    assert flat(err).count("error:") == 1 and "interrupted" in err


@pytest.mark.parametrize("ours", [True, False])
def test_ctrl_c_inside_exec_of_a_string_still_exits_130(tmp_path, ours):
    """What made the test above fail 1 run in 12: Ctrl-C while ``dataclasses`` runs ``exec``
    on a string marks the KeyboardInterrupt unhandled in CPython, which then ends a process
    that caught it with SIGINT (-2).  The console script's own handler raises a subclass,
    which does not.  Deterministic: the signal is sent from inside the exec.  Run with
    ``-m`` as the console script is (``-c`` and a script path exit inside CPython's own
    handling of SystemExit, before the check)."""
    script = (
        "import os, signal, sys\n"
        "from agentcomm.cli import entry\n"
        # Python's own handler, as it installs it at start-up unless SIGINT is ignored: a
        # process started in the background by a non-interactive shell inherits SIGINT
        # ignored, and then nothing would raise at all.
        f"signal.signal(signal.SIGINT, entry._on_sigint if {ours} else "
        "signal.default_int_handler)\n"
        "try:\n"
        "    exec('import os, signal; os.kill(os.getpid(), signal.SIGINT); x = 1')\n"
        "except KeyboardInterrupt:\n"
        "    sys.exit(130)\n")
    (tmp_path / "ctrl_c_in_exec.py").write_text(script)
    proc = subprocess.run([sys.executable, "-m", "ctrl_c_in_exec"], capture_output=True,
                          text=True, timeout=60, cwd=tmp_path,
                          env={**os.environ, "PYTHONPATH": f"{tmp_path}:{ROOT}"})
    if ours:
        assert proc.returncode == 130, proc.stderr
    elif proc.returncode == 130:
        pytest.skip("this Python no longer marks a caught KeyboardInterrupt from exec as "
                    "unhandled (the workaround is then not needed)")
    else:  # the CPython behaviour the workaround is for, so the test above can fail
        assert proc.returncode == -signal.SIGINT, proc.stderr
