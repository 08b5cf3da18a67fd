"""The attacks of issue 10 against running runs (tests/deploy/attackers.py makes them).

Every attack, against every setup, must either leave the results identical to ``bench`` or
fail the run with a message naming the forgery; none may end with exit 0 and other results.

* the default setup: ``agentcomm up`` with the run key it makes itself, an attacker on its
  Zenoh network with no key;
* an insider: the attacker holds one agent's key file (a compromised agent host) and signs
  with it whatever it may not say;
* the secured setup (``agentcomm security init``, ``up --zenoh-config DIR/up.json5``): an
  outsider cannot even connect (test_deploy_security.py); the attacker here is an insider
  with agent 1's certificate, password and run key.
"""

from __future__ import annotations

import json
import subprocess
import sys

import pytest
from attackers import Attacker
from deploy_helpers import free_port, reference, wait_port, zenoh_client

from agentcomm.protocol.auth import RoleKeys, derive_role_keys, roster
from agentcomm.settings import ChannelSettings

pytestmark = pytest.mark.net

UP = ["--task", "nav", "--method", "resilient", "--loss", "0.3", "--episodes", "3",
      "--concurrency", "2", "--json", "--timeout", "20"]


def _attacked_up(procs, tmp_path, keys: RoleKeys | None, up_args: list[str],
                 env: dict[str, str], secure=None) -> tuple[subprocess.Popen, str, Attacker]:
    port = free_port()
    ep = f"{'tls' if secure else 'tcp'}/127.0.0.1:{port}"
    run = procs.run_id("atk")
    if "--record" not in up_args:
        up_args = [*up_args, "--no-record"]
    up = procs.start("up", ["up", "--run", run, "--listen", ep, *UP, *up_args],
                     stdout=subprocess.PIPE, env=env)
    wait_port(port)
    if secure is None:
        session = zenoh_client(ep)
    else:  # an insider: agent 1's own certificate and password
        from test_deploy_security import client
        session = client(secure, port, "agent-1")
    attacker = Attacker(session, run, keys=keys).start()
    try:
        out = procs.communicate("up", 180)
    finally:
        attacker.close()
        session.close()
    return up, out, attacker


def _check(up, out: str, attacker: Attacker, procs, need_bad_tag: bool = True) -> None:
    log = procs.log("up")
    assert up.returncode == 0, log[-3000:]
    assert json.loads(out)["episodes"] == reference("nav", "resilient",
                                                    ChannelSettings(loss=0.3), 3)
    assert "PWNED" not in log and "\x1b" not in log, log[-2000:]
    for what in ("start", "rx", "stop", "error", "tx", "alive", "replay"):
        assert attacker.sent.get(what, 0) > 0, (what, attacker.sent)
    rejected = attacker.rejected()
    assert not need_bad_tag or rejected.get("bad_tag", 0) > 0, rejected


def test_attacks_on_the_default_setup_change_nothing(procs, tmp_path) -> None:
    """up with the key it makes itself; the attacker has no key."""
    up, out, attacker = _attacked_up(procs, tmp_path, None, [], {"AGENTCOMM_RUN_KEY": ""})
    _check(up, out, attacker, procs)


def test_a_compromised_agent_can_sign_only_as_itself(procs, tmp_path) -> None:
    """The attacker holds agent 1's key file (derived from the run's master, as security
    init writes it): starts, stops, deliveries and other senders' copies it signs with it
    are rejected just the same."""
    master = json.loads(procs.run_key.read_text())
    stolen = derive_role_keys(bytes.fromhex(master["master"]), "agent-1",
                              roster(master["agents"]))
    up, out, attacker = _attacked_up(procs, tmp_path, stolen,
                                     ["--run-key", str(procs.run_key)], {})
    _check(up, out, attacker, procs)


def test_attacks_on_the_secured_setup_change_nothing(procs, tmp_path) -> None:
    d = tmp_path / "secure"
    r = subprocess.run([sys.executable, "-m", "agentcomm.cli", "security", "init", str(d),
                        "--agents", "4"], capture_output=True, text=True, timeout=60)
    assert r.returncode == 0, r.stderr
    stolen = RoleKeys.from_json((d / "agent-1.run.key").read_text(), want="agent-1")
    rec = tmp_path / "secured.mcap"
    up, out, attacker = _attacked_up(procs, tmp_path, stolen,
                                     ["--zenoh-config", str(d / "up.json5"), "--record",
                                      str(rec)],
                                     {"AGENTCOMM_RUN_KEY": ""}, secure=d)
    # The ACL drops most forgeries at the router; agent 1's own keys (tx/1, act/1) are the
    # only ones its forgeries reach roles on, and those are rejected for their tags.
    _check(up, out, attacker, procs, need_bad_tag=False)
    # The roles that refused something handed their final counts to the recorder through
    # the ACL (a query and its reply) as they exited.
    info = subprocess.run([sys.executable, "-m", "agentcomm.cli", "info", str(rec), "--json"],
                          capture_output=True, text=True, timeout=60)
    assert info.returncode == 0, info.stderr
    recorded = json.loads(info.stdout)["rejections"]
    assert recorded and all(r["final"] for r in recorded.values()), recorded
