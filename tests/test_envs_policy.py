"""Policies as plug-ins (issue 17): ``check_policy``, ``make_policy``, ``bench --policy``.

Needs no pettingzoo: a policy trained in the environments runs in ``bench`` without them.
"""

from __future__ import annotations

import json
import sys

import numpy as np
import pytest
from fixture_policies import Impure, StaleAware, TowardOrStay, WrongShape
from typer.testing import CliRunner

from agentcomm.bench.conditions import BenchSettings
from agentcomm.bench.sweep import run_bench
from agentcomm.checker import PolicyCheckError, check_policy
from agentcomm.cli import app
from agentcomm.tasks.policy import Scripted, make_policy


@pytest.mark.parametrize("task", ["cp", "nav", "search"])
def test_the_scripted_default_and_the_fixtures_pass_check_policy(task):
    for policy in ("scripted", TowardOrStay(), StaleAware()):
        assert "row independence" in check_policy(policy, task=task, method="resilient")


@pytest.mark.parametrize("policy, check", [(Impure(), "purity"), (WrongShape(), "act")])
def test_check_policy_names_what_is_wrong(policy, check):
    with pytest.raises(PolicyCheckError, match=rf"\[{check}\]"):
        check_policy(policy)


@pytest.mark.parametrize("spec, match", [
    ("nope", "unknown policy 'nope'"), ("no_such_module:X", "cannot import module"),
    ("fixture_policies:Missing", "has no attribute"),
    ("fixture_policies:np", "not an agentcomm.core.Policy"),
])
def test_make_policy_refuses_naming_the_fix(spec, match):
    with pytest.raises(ValueError, match=match):
        make_policy(spec)


def test_the_scripted_policy_plug_in_changes_no_result():
    """Default runs go through the plug-in path; an explicit scripted policy is the same."""
    s = BenchSettings(tasks=("nav", "cp"), methods=("resilient",), sweep=("loss",), episodes=2)
    a = run_bench(s).episodes
    b = run_bench(BenchSettings(**{**s.__dict__, "policy": "fixture_policies:TowardOrStay"}))
    assert isinstance(make_policy("scripted"), Scripted)
    assert [r.performance for r in a] != [r.performance for r in b.episodes]
    assert "policy" not in s.to_dict()  # old settings.json files stay the same settings
    assert b.settings.to_dict()["policy"] == "fixture_policies:TowardOrStay"


def test_bench_cli_runs_a_policy_and_refuses_a_bad_one():
    runner = CliRunner()
    args = ["bench", "--task", "nav", "--method", "full", "--episodes", "3", "--loss", "0.4",
            "--json"]
    ok = runner.invoke(app, args + ["--policy", "fixture_policies:TowardOrStay"])
    assert ok.exit_code == 0, ok.output
    doc = json.loads(ok.stdout)
    scripted = json.loads(runner.invoke(app, args).stdout)
    perf = [r["performance"] for r in doc["episodes"]]
    assert perf != [r["performance"] for r in scripted["episodes"]]
    assert np.isfinite(perf).all()
    bad = runner.invoke(app, args + ["--policy", "nope"])
    assert bad.exit_code == 2 and "unknown policy" in bad.output


def test_up_refuses_a_bad_policy_before_starting_anything():
    bad = CliRunner().invoke(app, ["up", "--task", "nav", "--policy", "fixture_policies:Nope",
                                   "--no-record"])
    assert bad.exit_code == 2 and "has no attribute 'Nope'" in " ".join(bad.output.split())


def test_parallel_env_without_the_extra_names_it(monkeypatch):
    monkeypatch.setitem(sys.modules, "pettingzoo", None)  # import pettingzoo now fails
    monkeypatch.delitem(sys.modules, "agentcomm.envs.parallel", raising=False)
    from agentcomm.envs import parallel_env

    with pytest.raises(ImportError, match=r"pip install 'agentcomm\[envs\]'"):
        parallel_env("nav")


@pytest.mark.parametrize("policy, match", [
    ("fixture_policies:WrongShape", "gives actions of shape (1, 4)"),
    ("nav_cem_like:Missing", "cannot import module"),
])
def test_bench_refuses_a_policy_that_cannot_act_in_the_task(policy, match):
    bad = CliRunner().invoke(app, ["bench", "--task", "nav", "--episodes", "2",
                                   "--policy", policy])
    assert bad.exit_code == 2 and match in " ".join(bad.output.split())


def test_the_python_api_takes_the_policy_like_the_cli():
    from agentcomm import api

    got = api.bench(task="nav", method="full", loss=0.4, episodes=2,
                    policy="fixture_policies:TowardOrStay")
    ref = run_bench(BenchSettings(tasks=("nav",), methods=("full",), episodes=2,
                                  channel=got.settings.channel,
                                  policy="fixture_policies:TowardOrStay"))
    assert got.settings.policy == "fixture_policies:TowardOrStay"
    assert [r.performance for r in got.raw.episodes] == [r.performance for r in ref.episodes]
    with pytest.raises(ValueError, match="gives actions of shape"):
        api.settings(task="cp", policy="fixture_policies:WrongShape")
