"""The run-key options of the roles and `agentcomm security init`: every mistake is one line
naming the fix, exit status 2, before any session is opened (issue 10)."""

from __future__ import annotations

import json

import pytest
from typer.testing import CliRunner

from agentcomm.cli.main import app
from agentcomm.protocol.auth import FILE_FORMAT, RoleKeys, derive_role_keys, roster

runner = CliRunner()


@pytest.fixture(autouse=True)
def _no_key_env(monkeypatch):
    monkeypatch.delenv("AGENTCOMM_RUN_KEY", raising=False)
    monkeypatch.delenv("AGENTCOMM_INSECURE", raising=False)
    monkeypatch.delenv("AGENTCOMM_ZENOH_CONFIG", raising=False)


def _agent(*args: str):
    return runner.invoke(app, ["agent", "--id", "0", "--run", "x", "--connect",
                               "tcp/127.0.0.1:9", *args])


def _err(r) -> str:
    return " ".join(r.output.split())


def test_a_role_needs_a_key_or_insecure(tmp_path) -> None:
    r = _agent()
    assert r.exit_code == 2 and "no run key" in _err(r) and "--insecure" in _err(r)
    key = tmp_path / "env.run.key"
    key.write_text(derive_role_keys(b"\0" * 32, "env", roster(4)).to_json())
    key.chmod(0o600)
    r = _agent("--run-key", str(key))
    assert r.exit_code == 2 and "env's, not agent-0's" in _err(r)
    r = _agent("--run-key", str(key), "--insecure")
    assert r.exit_code == 2 and "exclude each other" in _err(r)
    key.chmod(0o644)
    r = _agent("--run-key", str(key))
    assert r.exit_code == 2 and f"chmod 600 {key}" in _err(r)
    r = _agent("--run-key", str(tmp_path / "none.key"))
    assert r.exit_code == 2 and "security init" in _err(r)


def test_up_with_part_of_the_roles_needs_the_runs_key(tmp_path) -> None:
    r = runner.invoke(app, ["up", "--roles", "env,proxy", "--no-record"])
    assert r.exit_code == 2 and "--run-key DIR/run.key" in _err(r)
    role = tmp_path / "agent.key"
    role.write_text(derive_role_keys(b"\0" * 32, "agent-0", roster(4)).to_json())
    role.chmod(0o600)
    r = runner.invoke(app, ["up", "--run-key", str(role), "--no-record"])
    assert r.exit_code == 2 and "master key file" in _err(r)
    small = tmp_path / "run.key"
    small.write_text(json.dumps({"format": FILE_FORMAT, "master": "00" * 32, "agents": 2}))
    small.chmod(0o600)
    r = runner.invoke(app, ["up", "--run-key", str(small), "--agents", "4", "--no-record"])
    assert r.exit_code == 2 and "--agents 4" in _err(r)


def test_security_init_writes_role_files_that_load(tmp_path) -> None:
    d = tmp_path / "s"
    r = runner.invoke(app, ["security", "init", str(d), "--agents", "2"])
    assert r.exit_code == 0, r.output
    keys = RoleKeys.from_json((d / "agent-1.run.key").read_text(), want="agent-1")
    master = json.loads((d / "run.key").read_text())
    assert keys.pairs == derive_role_keys(bytes.fromhex(master["master"]), "agent-1",
                                          roster(2)).pairs
    assert "agent-1" in (d / "HOSTS.txt").read_text()
    r = runner.invoke(app, ["security", "init", str(d)])
    assert r.exit_code == 2 and "not empty" in _err(r)
