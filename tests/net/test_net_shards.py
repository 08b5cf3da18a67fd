"""``up --shards K``: K pipelines that share nothing (each its own hub, run key and roles)
over every K-th planned episode.  The merged results are the single pipeline's, a pipeline
that fails stops the others, and nothing is left behind (issue 11: the published sweep
through the processes fills both cores)."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from net_helpers import killed_on_exit, role_children

from agentcomm.bench.conditions import BenchSettings
from agentcomm.bench.results import json_document
from agentcomm.bench.sweep import run_bench

pytestmark = [pytest.mark.net, pytest.mark.slow]


def test_three_pipelines_equal_bench(no_orphans) -> None:
    """A sweep with a silent method (run once per seed, reported under every level, whose
    rows then come from another pipeline's episodes) and two tasks, over three pipelines."""
    from net_helpers import agentcomm_up

    _, doc, _ = agentcomm_up("--task", "nav", "--task", "search", "--method", "no-comm",
                             "--method", "resilient", "--sweep", "loss", "--episodes", "2",
                             "--concurrency", "8", "--shards", "3", "--no-record")
    ref = BenchSettings(tasks=("nav", "search"), methods=("no-comm", "resilient"),
                        sweep=("loss",), episodes=2)
    expected = json.loads(json.dumps(json_document(run_bench(ref))))
    assert doc["episodes"] == expected["episodes"]
    assert doc["summary"] == expected["summary"]
    roles = sorted(p["role"] for p in doc["processes"])
    assert roles == sorted(["agent"] * 12 + ["coordinator", "env", "proxy"] * 3)
    assert len({p["pid"] for p in doc["processes"]}) == 21
    assert (doc["pipelines"], doc["concurrency"]) == (3, 8)


def _pipelines(up: int) -> dict[str, dict[str, int]]:
    """{run id: {'agent 2': pid, 'env': pid, ...}} of the role processes ``up`` started."""
    out: dict[str, dict[str, int]] = {}
    for child, name, args in role_children(up):
        out.setdefault(args[args.index("--run") + 1], {})[name] = child
    return out


def _start(run: str) -> subprocess.Popen:
    return subprocess.Popen(
        [sys.executable, "-m", "agentcomm.cli", "up", "--task", "nav", "--episodes", "500",
         "--concurrency", "2", "--timeout", "10", "--run", run, "--shards", "2",
         "--no-record"],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
        env={**os.environ, "COLUMNS": "250"})


def _wait_started(up: subprocess.Popen, n: int = 7) -> dict[str, dict[str, int]]:
    """Wait (bounded) until both pipelines have all their roles."""
    deadline = time.monotonic() + 90
    while time.monotonic() < deadline and up.poll() is None:
        pipes = _pipelines(up.pid)
        if len(pipes) == 2 and all(len(p) == n for p in pipes.values()):
            return pipes
        time.sleep(0.2)
    up.kill()
    raise AssertionError(f"the pipelines did not start: {up.communicate()}")


def test_a_failed_pipeline_stops_the_others(no_orphans) -> None:
    from agentcomm.transport.keys import new_run_id
    run = new_run_id()
    with killed_on_exit(_start(run)) as up:
        pipes = _wait_started(up)
        pid = pipes[f"{run}-1"]["agent 2"]
        os.kill(pid, signal.SIGKILL)
        _, err = up.communicate(timeout=90)
    assert up.returncode == 1, err
    text = " ".join(err.split())
    assert "shard 1 of 2" in text and "agent 2" in text and f"pid {pid}" in text, text
    assert "the roles' logs are kept in" in text
    kept = Path(text.split("the roles' logs are kept in ", 1)[1].split()[0])
    assert sorted(p.name for p in kept.iterdir()) == ["shard0", "shard1"]
    assert (kept / "shard1" / "agent-2.log").exists()


def test_ctrl_c_stops_every_pipeline(no_orphans) -> None:
    from agentcomm.transport.keys import new_run_id
    with killed_on_exit(_start(new_run_id())) as up:
        _wait_started(up)
        up.send_signal(signal.SIGINT)
        _, err = up.communicate(timeout=90)
    assert up.returncode == 130, err
    assert "interrupted" in err
