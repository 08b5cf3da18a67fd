"""Secured Zenoh, on loopback, with the very files of docs/security.md:

* the examples parse as Zenoh configs and ``--zenoh-config`` refuses bad files clearly;
* a TLS run (``agentcomm up`` through a TLS router) completes with the in-process results, and
  a plain-TCP client is not admitted on the TLS port;
* a role with a wrong password (or none) is refused with a message that says so;
* under the access-control list a whole run completes unchanged, while rogue sessions that
  publish on ``rx/**`` and ``obs/**`` (with the agent's, the environment's and an observer's
  credentials) never reach anyone.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import threading
import time

import pytest
from deploy_helpers import (
    AGENTCOMM,
    free_port,
    reference,
    wait_port,
    write_doc_files,
    zenoh_client,
)

from agentcomm.settings import ChannelSettings
from agentcomm.transport.security import ZenohConfigError, load

pytestmark = pytest.mark.net
WIDE = {**os.environ, "COLUMNS": "1000"}  # error messages on one line
needs_openssl = pytest.mark.skipif(shutil.which("openssl") is None,
                                   reason="openssl is needed to make the test certificates")


def test_doc_examples_are_valid_zenoh_configs(tmp_path) -> None:
    files = write_doc_files(tmp_path)
    assert {"make-pki.sh", "tls.json5", "users.txt", "router-acl.json5", "proxy.json5",
            "env.json5", "coordinator.json5", "agent.json5"} <= set(files)
    for name in ("router-acl.json5", "proxy.json5", "env.json5", "coordinator.json5",
                 "agent.json5"):
        load(files[name])  # relative dictionary_file resolved against the file's directory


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
                                    "tcp/127.0.0.1:9", "--zenoh-config",
                                    str(tmp_path / "missing.json5")],
                       capture_output=True, text=True, timeout=30, env=WIDE)
    assert r.returncode == 2, r.stderr
    text = r.stderr
    assert "missing.json5" in text and "does not exist" in text, text


@needs_openssl
def test_tls_run_completes_and_plain_tcp_is_not_admitted(procs, tmp_path) -> None:
    files = write_doc_files(tmp_path, make_pki=True)
    port = free_port()
    tls = f"tls/127.0.0.1:{port}"
    procs.start("router", ["router", "--listen", tls, "--zenoh-config", str(files["tls.json5"])])
    wait_port(port)
    run = procs.run_id("tls")
    up = subprocess.run(AGENTCOMM + ["up", "--run", run, "--connect", tls, "--zenoh-config",
                                     str(files["tls.json5"]), "--task", "nav", "--method",
                                     "resilient", "--loss", "0.3", "--episodes", "2",
                                     "--no-record", "--json", "--timeout", "20"],
                        capture_output=True, text=True, timeout=120)
    assert up.returncode == 0, up.stderr[-3000:]
    doc = json.loads(up.stdout)
    assert doc["episodes"] == reference("nav", "resilient", ChannelSettings(loss=0.3), 2)
    # The same port does not admit a plain TCP session, nor TLS without the CA.
    for endpoint, extra in ((f"tcp/127.0.0.1:{port}", {}), (tls, {})):
        with pytest.raises(Exception, match="Unable to connect"):
            zenoh_client(endpoint, extra, timeout_ms=1500).close()


def test_wrong_password_is_refused_with_a_clear_message(procs, tmp_path) -> None:
    files = write_doc_files(tmp_path)
    port = free_port()
    ep = f"tcp/127.0.0.1:{port}"
    procs.start("router", ["router", "--listen", ep, "--zenoh-config",
                           str(files["router-acl.json5"])])
    wait_port(port)
    wrong = tmp_path / "wrong.json5"
    wrong.write_text(files["agent.json5"].read_text().replace("change-me-agent", "guess"))
    run = procs.run_id("pw")
    started = time.monotonic()
    bad = procs.start("wrong", ["agent", "--id", "0", "--run", run, "--connect", ep,
                                "--zenoh-config", str(wrong)])
    none = procs.start("none", ["agent", "--id", "1", "--run", run, "--connect", ep])
    assert bad.wait(timeout=40) == 1
    assert none.wait(timeout=40) == 1
    took = time.monotonic() - started
    msg = procs.log("wrong")
    assert "refused" in msg and "wrong user/password" in msg and str(wrong) in msg, msg
    assert "requires a user/password" in procs.log("none"), procs.log("none")
    assert took < 30
    # The right password gets in.
    ok = zenoh_client(ep, {"transport/auth/usrpwd/user": "agent",
                           "transport/auth/usrpwd/password": "change-me-agent"})
    ok.close()


class Rogues:
    """Sessions that keep publishing on keys they may not use, and a listener (the observer
    user, which may subscribe to everything) that counts what reaches subscribers."""

    MARK = b"ROGUE"

    def __init__(self, ep: str, run: str) -> None:
        self.run = run
        self.seen_rogue = 0
        self.seen_rx = 0
        self.seen_obs = 0
        self.sessions = []
        self.stop = threading.Event()
        creds = {"agent": "change-me-agent", "env": "change-me-env",
                 "observer": "change-me-observer"}
        self.listener = self._open(ep, "observer", creds["observer"])
        self.subs = [self.listener.declare_subscriber(f"agentcomm/{run}/{k}/**", self._seen)
                     for k in ("rx", "obs")]
        # Who tries what: an agent's and the observer's credentials on rx and obs, the
        # environment's on rx (it may publish obs, legitimately).
        self.plan = [(self._open(ep, user, creds[user]), keys) for user, keys in (
            ("agent", ["rx/0", "rx/1", "obs/2", "rx/coordinator"]),
            ("observer", ["rx/3", "obs/0"]),
            ("env", ["rx/0", "rx/2"]))]
        self.thread = threading.Thread(target=self._loop, daemon=True)
        self.puts = 0

    def _open(self, ep, user, password):
        s = zenoh_client(ep, {"transport/auth/usrpwd/user": user,
                              "transport/auth/usrpwd/password": password})
        self.sessions.append(s)
        return s

    def _seen(self, sample) -> None:
        data = sample.payload.to_bytes()
        if data.startswith(self.MARK):
            self.seen_rogue += 1
        elif "/rx/" in str(sample.key_expr):
            self.seen_rx += 1
        else:
            self.seen_obs += 1

    def _loop(self) -> None:
        import os
        while not self.stop.wait(0.01):
            for session, keys in self.plan:
                for k in keys:
                    session.put(f"agentcomm/{self.run}/{k}", self.MARK + os.urandom(40))
                    self.puts += 1

    def close(self) -> None:
        self.stop.set()
        if self.thread.is_alive():
            self.thread.join(timeout=5)
        for s in reversed(self.sessions):
            s.close()


def test_acl_run_completes_and_rogue_puts_never_reach_an_agent(procs, tmp_path) -> None:
    files = write_doc_files(tmp_path)
    port = free_port()
    ep = f"tcp/127.0.0.1:{port}"
    procs.start("router", ["router", "--listen", ep, "--zenoh-config",
                           str(files["router-acl.json5"])])
    wait_port(port)
    run = procs.run_id("acl")
    common = ["--run", run, "--connect", ep, "--timeout", "20"]
    rogues = Rogues(ep, run)
    try:
        procs.start("proxy", ["proxy", *common, "--loss", "0.3",
                              "--zenoh-config", str(files["proxy.json5"])])
        procs.start("coordinator", ["coordinator", *common,
                                    "--zenoh-config", str(files["coordinator.json5"])])
        for a in range(4):
            procs.start(f"agent{a}", ["agent", "--id", str(a), *common,
                                      "--zenoh-config", str(files["agent.json5"])])
        rogues.thread.start()
        env = procs.start("env", ["env", *common, "--task", "nav", "--method", "resilient",
                                  "--episodes", "2", "--json",
                                  "--zenoh-config", str(files["env.json5"])],
                          stdout=subprocess.PIPE)
        out, _ = env.communicate(timeout=120)
        assert env.returncode == 0, procs.logs()
    finally:
        rogues.close()
    doc = json.loads(out)
    assert doc["episodes"] == reference("nav", "resilient", ChannelSettings(loss=0.3), 2)
    for name in ["proxy", "coordinator"] + [f"agent{a}" for a in range(4)]:
        assert procs.procs[name].wait(timeout=15) == 0, procs.log(name)
        assert "rejected a message" not in procs.log(name), procs.log(name)
    assert rogues.puts > 50, "the rogue sessions did not get to publish"
    assert rogues.seen_rx > 0 and rogues.seen_obs > 0, "the listener saw no legitimate traffic"
    assert rogues.seen_rogue == 0, f"{rogues.seen_rogue} rogue puts reached a subscriber"


def test_without_the_acl_the_same_rogue_puts_arrive(procs, tmp_path) -> None:
    """The control experiment: the rogue sessions above are not stopped by anything but the
    access-control list (with passwords only, every put reaches the listener)."""
    files = write_doc_files(tmp_path)
    no_acl = tmp_path / "no-acl.json5"
    no_acl.write_text('{ transport: { auth: { usrpwd: { dictionary_file: "users.txt" } } } }')
    assert files["users.txt"].exists()
    port = free_port()
    ep = f"tcp/127.0.0.1:{port}"
    procs.start("router", ["router", "--listen", ep, "--zenoh-config", str(no_acl)])
    wait_port(port)
    rogues = Rogues(ep, procs.run_id("noacl"))
    try:
        rogues.thread.start()
        deadline = time.monotonic() + 10
        while rogues.seen_rogue < 50 and time.monotonic() < deadline:
            time.sleep(0.05)
    finally:
        rogues.close()
    assert rogues.seen_rogue >= 50
