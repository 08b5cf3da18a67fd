"""Batches on a Dask cluster (issue 14): byte-identical to a local run, and a worker killed
mid-run costs nothing but time (its batches are rescheduled)."""

from __future__ import annotations

import os
import signal

import pytest

from agentcomm.bench.conditions import BenchSettings
from agentcomm.bench.results import _results_csv
from agentcomm.bench.sweep import run_bench

distributed = pytest.importorskip(
    "distributed", reason="needs the cluster extra: pip install 'agentcomm[cluster]'")

from agentcomm.bench.cluster import DaskExecutor  # noqa: E402

SETTINGS = BenchSettings(tasks=("nav", "search"), methods=("full", "resilient", "no-comm"),
                         sweep=("loss", "latency", "conflict"), episodes=3)


class KillOnFirst(DaskExecutor):
    """Kills a worker that still has batches to run when the first batch comes back."""

    killed: str | None = None

    def run(self, jobs, done):
        def first(i, res):
            if self.killed is None:
                busy = [w for w, keys in self.client.processing().items() if keys]
                assert busy, "no worker had work left to lose: the test would prove nothing"
                self.killed = busy[-1]
                pid = self.client.run(os.getpid, workers=[self.killed])[self.killed]
                os.kill(pid, signal.SIGKILL)  # a worker process this test's cluster started
            done(i, res)

        super().run(jobs, first)


def test_two_worker_cluster_survives_a_killed_worker_with_identical_results():
    local = run_bench(SETTINGS)
    with KillOnFirst(workers=2) as ex:
        assert ex.n_workers == 2
        seen = []
        remote = run_bench(SETTINGS, progress=lambda n, label: seen.append(n), executor=ex)
        assert ex.killed is not None
        assert ex.killed not in ex.client.scheduler_info()["workers"]  # it really went away
    assert _results_csv(remote) == _results_csv(local)
    assert sum(seen) == remote.unique_episodes == local.unique_episodes
    assert remote.batches == local.batches > 2


def test_executor_refuses_bad_arguments():
    from agentcomm.settings import SettingsError

    for kw in ({}, {"address": "tcp://x:1", "workers": 2}, {"workers": 0}):
        with pytest.raises(SettingsError):
            DaskExecutor(**kw)


def test_cli_workers_writes_the_same_files_as_a_local_run(tmp_path):
    from typer.testing import CliRunner

    from agentcomm.cli import app

    args = ["bench", "--task", "cp", "--method", "resilient", "--sweep", "stale",
            "--episodes", "2"]
    a = CliRunner().invoke(app, [*args, "--workers", "2", "--out", str(tmp_path / "a")])
    b = CliRunner().invoke(app, [*args, "--out", str(tmp_path / "b")])
    assert a.exit_code == 0 and b.exit_code == 0, a.output
    for name in ("results.csv", "summary.csv", "settings.json"):
        assert (tmp_path / "a" / name).read_bytes() == (tmp_path / "b" / name).read_bytes()
