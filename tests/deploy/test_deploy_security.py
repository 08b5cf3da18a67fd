"""Secured Zenoh on loopback, with the directory ``agentcomm security init`` writes
(docs/security.md):

* the files: private ones mode 0600, every config parses, ``--zenoh-config`` refuses bad
  files clearly;
* ``agentcomm up --zenoh-config DIR/up.json5`` (TLS only, mutual TLS, a user per role, the
  ACL, run keys beside the configs) gives the in-process results;
* mutual TLS: a client with only ``ca.pem``, or without its password, is not admitted; a
  wrong password is refused with a message that says so;
* the ACL: with a role's own certificate and password, everything that role may not publish
  (another agent's ``tx``, ``rx``, ``obs``, ``ctl``, another role's liveliness token) never
  reaches a subscriber, while what it may publish does.
"""

from __future__ import annotations

import json
import os
import stat
import subprocess
import time

import pytest
from deploy_helpers import AGENTCOMM, free_port, reference, wait_port

from agentcomm.settings import ChannelSettings
from agentcomm.transport.security import ZenohConfigError, load

pytestmark = pytest.mark.net
WIDE = {**os.environ, "COLUMNS": "1000"}  # error messages on one line


def _init(directory, agents: int = 4) -> None:
    r = subprocess.run(AGENTCOMM + ["security", "init", str(directory), "--agents",
                                    str(agents)], capture_output=True, text=True, timeout=60)
    assert r.returncode == 0, r.stderr


@pytest.fixture(scope="module")
def secure(tmp_path_factory):
    d = tmp_path_factory.mktemp("secure") / "secure"
    _init(d)
    return d


def client(d, port: int, label: str | None, *, cert: bool = True, password: bool = True,
           timeout_ms: int = 2500):
    """A raw Zenoh client on the secured router, as ``label`` would connect (or less)."""
    import zenoh
    c = zenoh.Config()
    for k, v in {"mode": "client", "connect/endpoints": [f"tls/127.0.0.1:{port}"],
                 "listen/endpoints": [], "scouting/multicast/enabled": False,
                 "connect/timeout_ms": timeout_ms, "connect/exit_on_failure": True,
                 "transport/link/tls/root_ca_certificate": str(d / "ca.pem")}.items():
        c.insert_json5(k, json.dumps(v))
    if label is not None:
        own = json.loads((d / f"{label}.json5").read_text())["transport"]
        if cert:
            c.insert_json5("transport/link/tls/enable_mtls", "true")
            for k in ("connect_certificate", "connect_private_key"):
                c.insert_json5(f"transport/link/tls/{k}",
                               json.dumps(str(d / own["link"]["tls"][k])))
        if password:
            c.insert_json5("transport/auth/usrpwd", json.dumps(own["auth"]["usrpwd"]))
    return zenoh.open(c)


def test_init_writes_private_files_and_valid_configs(secure, tmp_path) -> None:
    names = {p.name for p in secure.iterdir()}
    labels = ["env", "proxy", "coordinator", "up"] + [f"agent-{i}" for i in range(4)]
    for label in labels:
        assert {f"{label}.json5", f"{label}.pem", f"{label}.tls.key",
                f"{label}.run.key"} <= names, label
        load(secure / f"{label}.json5")
    for name in ("router.json5", "up.json5"):
        c = load(secure / name)
        assert json.loads(c.get_json("access_control/default_permission")) == "deny"
    assert stat.S_IMODE(secure.stat().st_mode) == 0o700
    for p in secure.iterdir():
        private = p.suffix in (".key", ".json5") or p.name == "users.txt"
        mode = stat.S_IMODE(p.stat().st_mode)
        assert (mode == 0o600) if private else (mode & 0o077 == 0o044), (p.name, oct(mode))
    # A role's run key file holds its pair keys only, never the master.
    agent = json.loads((secure / "agent-2.run.key").read_text())
    assert "master" not in agent and agent["role"] == "agent-2"
    # An existing directory is not overwritten; a bad count is refused.
    for args in ([str(secure)], [str(tmp_path / "x"), "--agents", "0"]):
        r = subprocess.run(AGENTCOMM + ["security", "init", *args], capture_output=True,
                           text=True, timeout=30, env=WIDE)
        assert r.returncode == 2, r.stderr


def test_bad_zenoh_config_files_are_refused_clearly(tmp_path) -> None:
    bad = {"syntax.json5": "{ mode: ", "unknown.json5": "{ bogus: 1 }",
           "owned.json5": '{ mode: "router" }',
           "missing.json5": '{ transport: { link: { tls: { root_ca_certificate: "no.pem" } } } }'}
    expect = {"syntax.json5": "not a valid Zenoh config", "unknown.json5": "bogus",
              "owned.json5": "'mode', which agentcomm sets", "missing.json5": "does not exist"}
    for name, text in bad.items():
        (tmp_path / name).write_text(text)
        with pytest.raises(ZenohConfigError, match=expect[name]):
            load(tmp_path / name)
    # Through the CLI: refused before any session is opened, exit status 2, file named.
    r = subprocess.run(AGENTCOMM + ["agent", "--id", "0", "--run", "tbad", "--connect",
                                    "tcp/127.0.0.1:9", "--insecure", "--zenoh-config",
                                    str(tmp_path / "missing.json5")],
                       capture_output=True, text=True, timeout=30, env=WIDE)
    assert r.returncode == 2, r.stderr
    text = " ".join(r.stderr.split())
    assert "missing.json5" in text and "does not exist" in text, text


def test_secured_up_equals_bench(secure, procs) -> None:
    run = procs.run_id("sec")
    up = subprocess.run(AGENTCOMM + ["up", "--run", run, "--zenoh-config",
                                     str(secure / "up.json5"), "--task", "nav", "--method",
                                     "resilient", "--loss", "0.3", "--episodes", "2",
                                     "--no-record", "--json", "--timeout", "20"],
                        capture_output=True, text=True, timeout=120,
                        env={**WIDE, "AGENTCOMM_RUN_KEY": ""})
    assert up.returncode == 0, up.stderr[-3000:]
    assert json.loads(up.stdout)["episodes"] == reference("nav", "resilient",
                                                          ChannelSettings(loss=0.3), 2)


@pytest.fixture
def router(secure, procs):
    port = free_port()
    procs.start("router", ["router", "--listen", f"tls/127.0.0.1:{port}", "--zenoh-config",
                           str(secure / "router.json5")])
    wait_port(port)
    return port


def test_only_a_client_with_its_own_certificate_and_password_joins(secure, router,
                                                                   procs) -> None:
    for label, cert, password in ((None, False, False), ("agent-0", False, True),
                                  ("agent-0", True, False)):
        with pytest.raises(Exception, match="Unable to connect"):
            client(secure, router, label, cert=cert, password=password).close()
    client(secure, router, "agent-0").close()
    # A role with a wrong password is refused with a message that says so.
    wrong = secure.parent / "wrong.json5"
    own = json.loads((secure / "agent-0.json5").read_text())
    own["transport"]["auth"]["usrpwd"]["password"] = "guess"
    for k in ("root_ca_certificate", "connect_certificate", "connect_private_key"):
        own["transport"]["link"]["tls"][k] = str(secure / own["transport"]["link"]["tls"][k])
    wrong.write_text(json.dumps(own))
    bad = procs.start("wrong", ["agent", "--id", "0", "--run", procs.run_id("pw"),
                                "--connect", f"tls/127.0.0.1:{router}", "--zenoh-config",
                                str(wrong), "--run-key", str(secure / "agent-0.run.key")])
    assert bad.wait(timeout=40) == 1
    msg = " ".join(procs.log("wrong").split())
    assert "refused" in msg and "wrong user/password" in msg and "wrong.json5" in msg, msg


def test_the_acl_keeps_each_role_to_its_own_keys(secure, router) -> None:
    seen: list[str] = []
    sessions = [client(secure, router, "observer")]
    listener = sessions[0]
    subs = [listener.declare_subscriber("agentcomm/**", lambda s: seen.append(
                f"{s.key_expr} {s.payload.to_bytes().decode()}")),
            listener.liveliness().declare_subscriber(
                "agentcomm/**", lambda s: seen.append(f"alive {s.key_expr}"), history=True)]
    try:
        allowed, denied = set(), set()
        may = {"agent-0": ["tx/0", "act/0", "ctl/rejected/agent/0"],
               "proxy": ["rx/0", "ctl/load"], "env": ["obs/1", "ctl/stop", "ctl/start"],
               "coordinator": ["tx/coordinator"], "observer": []}
        every = ["tx/0", "tx/1", "tx/coordinator", "act/0", "act/1", "rx/0", "obs/1",
                 "ctl/stop", "ctl/start", "ctl/load", "ctl/rejected/agent/0"]
        tokens = {"agent-0": "agent/0", "proxy": "proxy/proxy", "observer": None}
        tokens_held = []
        for label, keys in may.items():
            s = client(secure, router, label)  # never the listener: it hears itself
            sessions.append(s)
            for k in every:
                s.put(f"agentcomm/r/{k}", label)
                (allowed if k in keys else denied).add(f"agentcomm/r/{k} {label}")
            if label in tokens:  # its own token, and agent 1's
                own = tokens[label]
                for who in ([own] if own else []) + ["agent/1"]:
                    tokens_held.append(s.liveliness().declare_token(
                        f"agentcomm/r/alive/{who}/1/{label}"))
                    (allowed if who == own else denied).add(
                        f"alive agentcomm/r/alive/{who}/1/{label}")
        deadline = time.monotonic() + 10
        while not allowed <= set(seen) and time.monotonic() < deadline:
            time.sleep(0.05)
        # A window for the negative check below: denied messages must never arrive, so a
        # slow host can only make this miss a leak, never fail a correct ACL.
        time.sleep(0.5)
        assert allowed <= set(seen), sorted(allowed - set(seen))
        assert not denied & set(seen), sorted(denied & set(seen))
    finally:
        for sub in subs:
            sub.undeclare()
        for s in dict.fromkeys(sessions):
            s.close()
