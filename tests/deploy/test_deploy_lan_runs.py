"""LAN runs that can be repeated (issue 10): roles started by hand, environments that come
and go.

* roles not kept (no ``--keep-roles``) exit by themselves once their environment is gone,
  within two leases, saying why;
* kept roles survive a killed environment and serve the next run, whose results equal
  ``bench`` (the plan's new nonce makes them forget the dead run's episodes);
* two environments on one run (same key): neither ends with exit 0 and other results.
"""

from __future__ import annotations

import json
import signal
import subprocess
import time

import pytest
from deploy_helpers import free_port, reference, wait_port

from agentcomm.settings import ChannelSettings
from agentcomm.transport.session import lease_ms

pytestmark = pytest.mark.net

NODES = ["proxy", "coordinator", "agent0", "agent1", "agent2", "agent3"]


def _roles(procs, keep_env_args: list[str] | None = None) -> tuple[list[str], str]:
    port = free_port()
    ep = f"tcp/127.0.0.1:{port}"
    procs.start("router", ["router", "--listen", ep])
    wait_port(port)
    run = procs.run_id("lan")
    common = ["--run", run, "--connect", ep, "--timeout", "20"]
    procs.start("proxy", ["proxy", *common, "--loss", "0.3"])
    procs.start("coordinator", ["coordinator", *common])
    for a in range(4):
        procs.start(f"agent{a}", ["agent", "--id", str(a), *common, "--method", "resilient"])
    return common, run


def _env(procs, name: str, common: list[str], episodes: int, *extra: str):
    return procs.start(name, ["env", *common, "--task", "nav", "--episodes", str(episodes),
                              "--concurrency", "2", "--json", *extra],
                       stdout=subprocess.PIPE)


def _wait_running(procs, name: str, seconds: float = 30) -> None:
    deadline = time.monotonic() + seconds
    while "running" not in procs.log(name):
        assert time.monotonic() < deadline, procs.logs()
        time.sleep(0.05)
    # Let episodes get under way before the caller kills the environment. Nothing asserted
    # depends on it: if the run ends first, the roles must exit all the same.
    time.sleep(0.5)


def test_roles_not_kept_exit_when_their_environment_is_gone(procs) -> None:
    common, _ = _roles(procs)
    env = _env(procs, "env", common, 200)
    _wait_running(procs, "env")
    env.send_signal(signal.SIGKILL)
    env.wait(timeout=10)
    bound = 2 * lease_ms() / 1000 + 5  # two leases, plus the hello's confirmation
    for name in NODES:
        code = procs.procs[name].wait(timeout=bound)
        assert code == 1, (name, code, procs.log(name))
        assert "is gone and did not keep this role" in procs.log(name), procs.log(name)


def test_kept_roles_survive_a_killed_environment_and_serve_the_next_run(procs) -> None:
    common, _ = _roles(procs)
    first = _env(procs, "env1", common, 200, "--keep-roles")
    _wait_running(procs, "env1")
    first.send_signal(signal.SIGKILL)
    first.wait(timeout=10)
    deadline = time.monotonic() + 2 * lease_ms() / 1000 + 5
    while not all("kept for the next run" in procs.log(n) for n in NODES):
        assert time.monotonic() < deadline, procs.logs()
        time.sleep(0.1)
    for name in NODES:
        assert procs.procs[name].poll() is None, procs.log(name)
    second = _env(procs, "env2", common, 2)  # not kept: the roles exit after it
    out = procs.communicate("env2", 120)
    assert second.returncode == 0, procs.logs()
    assert json.loads(out)["episodes"] == reference("nav", "resilient",
                                                    ChannelSettings(loss=0.3), 2)
    for name in NODES:
        assert procs.procs[name].wait(timeout=20) == 0, procs.log(name)


def test_two_environments_on_one_run_never_give_other_results(procs) -> None:
    """A second environment with the same run id and key (an operator's mistake, or a stolen
    environment key) starts while the first runs: the roles follow the newest plan, and
    whatever each environment gets back was acknowledged against the spec it sent, so each
    either fails (naming the forgery, or timing out) or has exactly the bench results."""
    common, _ = _roles(procs)
    a = _env(procs, "envA", common, 30, "--keep-roles")
    _wait_running(procs, "envA")
    b = procs.start("envB", ["env", *common, "--task", "nav", "--episodes", "6", "--seed", "7",
                             "--concurrency", "2", "--json", "--keep-roles"],
                    stdout=subprocess.PIPE)
    outs = {}
    for name, p, seed in (("envA", a, 42), ("envB", b, 7)):
        out = procs.communicate(name, 120)
        outs[name] = (p.returncode, out, seed)
    for name, (code, out, seed) in outs.items():
        if code == 0:
            assert json.loads(out)["episodes"] == reference(
                "nav", "resilient", ChannelSettings(loss=0.3), 30 if name == "envA" else 6,
                seed=seed), name
        else:
            assert procs.log(name).strip(), name
    assert any(code != 0 for code, _, _ in outs.values()), procs.logs()
    text = procs.log("envA") + procs.log("envB")
    assert "forgery" in text or "timed out" in text, text[-3000:]
