"""LAN: every role in its own Linux network namespace, joined by a bridge, over TCP on
addresses that exist only inside those namespaces (10.77.x.0/24, bridge in its own namespace:
nothing touches this machine's real interfaces).  Results equal the in-process run.

Zenoh shared memory is off ($AGENTCOMM_SHM=0): the namespaces share /dev/shm, and with it on
the payloads would skip the network (measured: 0.25 MB over the bridge instead of 13 MB); the
test asserts the bytes that crossed the bridge's ports.  The roles are kept (--keep-roles)
for three runs of the environment in a row, each equal to the in-process run (issue 10)."""

from __future__ import annotations

import contextlib
import json
import os
import shutil
import subprocess
import sys

import pytest

from agentcomm.bench.conditions import BenchSettings
from agentcomm.bench.results import json_document
from agentcomm.bench.sweep import run_bench
from agentcomm.settings import ChannelSettings
from agentcomm.tasks import make_task

pytestmark = [pytest.mark.net, pytest.mark.slow]

HOSTS = ("router", "proxy", "env", "coord", "agents_a", "agents_b")


def _ip(*args: str) -> None:
    subprocess.run(["ip", *args], check=True, capture_output=True, timeout=10)


class Lan:
    """A bridge namespace plus one namespace per host, each with one veth on the bridge."""

    def __init__(self) -> None:
        tag = f"{os.getpid() % 100000}"
        self.prefix = f"ac{tag}"
        self.subnet = 10 + os.getpid() % 200   # 10.77.<subnet>.0/24, only inside namespaces
        self.hub = f"{self.prefix}hub"
        self.ns = {h: f"{self.prefix}{h}" for h in HOSTS}
        self.addr = {h: f"10.77.{self.subnet}.{i + 1}" for i, h in enumerate(HOSTS)}
        self.made: list[str] = []

    def up(self) -> None:
        _ip("netns", "add", self.hub)
        self.made.append(self.hub)
        _ip("-n", self.hub, "link", "add", "br0", "type", "bridge")
        _ip("-n", self.hub, "link", "set", "br0", "up")
        for i, h in enumerate(HOSTS):
            ns = self.ns[h]
            _ip("netns", "add", ns)
            self.made.append(ns)
            outer = f"v{i}"
            _ip("-n", self.hub, "link", "add", outer, "type", "veth", "peer", "name", "eth0",
                "netns", ns)
            _ip("-n", self.hub, "link", "set", outer, "master", "br0")
            _ip("-n", self.hub, "link", "set", outer, "up")
            _ip("-n", ns, "addr", "add", f"{self.addr[h]}/24", "dev", "eth0")
            _ip("-n", ns, "link", "set", "eth0", "up")
            _ip("-n", ns, "link", "set", "lo", "up")

    def down(self) -> None:
        for ns in reversed(self.made):
            subprocess.run(["ip", "netns", "del", ns], capture_output=True, timeout=10)

    def popen(self, host: str, *args: str, **kw) -> subprocess.Popen:
        return subprocess.Popen(["ip", "netns", "exec", self.ns[host], sys.executable, "-m",
                                 "agentcomm.cli", *args], **kw)

    def bridge_bytes(self) -> int:
        """Bytes received by the bridge's ports from the hosts so far
        (/sys/class/net/v<i>/statistics/rx_bytes in the bridge's namespace)."""
        total = 0
        for i in range(len(HOSTS)):
            r = subprocess.run(["ip", "netns", "exec", self.hub, "cat",
                                f"/sys/class/net/v{i}/statistics/rx_bytes"],
                               capture_output=True, text=True, timeout=10, check=True)
            total += int(r.stdout)
        return total


def _can_make_namespaces() -> str | None:
    if shutil.which("ip") is None:
        return "the `ip` command (iproute2) is not installed"
    if os.geteuid() != 0:
        return "creating network namespaces needs root"
    probe = f"acprobe{os.getpid()}"
    r = subprocess.run(["ip", "netns", "add", probe], capture_output=True, text=True)
    if r.returncode != 0:
        return f"`ip netns add` fails here: {r.stderr.strip()}"
    subprocess.run(["ip", "netns", "del", probe], capture_output=True)
    return None


def test_roles_in_separate_namespaces_equal_in_process(no_orphans, tmp_path,
                                                      monkeypatch) -> None:
    why = _can_make_namespaces()
    if why:
        pytest.skip(f"LAN test needs network namespaces: {why}")
    from agentcomm.protocol.auth import FILE_FORMAT, new_master
    key = tmp_path / "run.key"
    key.write_text(json.dumps({"format": FILE_FORMAT, "master": new_master().hex(),
                               "agents": 4}))
    key.chmod(0o600)
    monkeypatch.setenv("AGENTCOMM_RUN_KEY", str(key))  # every role: the run's master key
    monkeypatch.setenv("AGENTCOMM_SHM", "0")  # the payloads must cross the bridge
    lan = Lan()
    procs: list[subprocess.Popen] = []
    docs = []
    try:
        lan.up()
        hub = f"tcp/{lan.addr['router']}:7447"
        common = ["--connect", hub, "--run", "lan1", "--timeout", "20"]
        logs = []

        def quiet_for(name: str) -> dict:
            logs.append(tmp_path / f"{name}.log")
            return {"stdout": subprocess.DEVNULL, "stderr": open(logs[-1], "wb")}  # noqa: SIM115

        def tails() -> str:
            return "\n".join(f"--- {p.name}\n{p.read_text()[-1500:]}" for p in logs)
        procs.append(lan.popen("router", "router", "--listen", hub, **quiet_for("router")))
        procs.append(lan.popen("proxy", "proxy", *common, "--loss", "0.5",
                               **quiet_for("proxy")))
        procs.append(lan.popen("coord", "coordinator", *common, **quiet_for("coord")))
        for a in range(4):
            host = "agents_a" if a < 2 else "agents_b"
            procs.append(lan.popen(host, "agent", "--id", str(a), *common, "--method",
                                   "resilient", **quiet_for(f"agent{a}")))
        before = lan.bridge_bytes()
        # Three runs on the same roles: kept twice, then told to exit.
        for keep in (["--keep-roles"], ["--keep-roles"], []):
            env = lan.popen("env", "env", *common, "--task", "nav", "--episodes", "2",
                            "--concurrency", "2", "--json", *keep, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)
            out, err = env.communicate(timeout=120)
            assert env.returncode == 0, err + tails()
            docs.append(json.loads(out))
        crossed = lan.bridge_bytes() - before
        # The other roles exit by themselves when the last environment is done.
        for p in procs[1:]:
            p.wait(timeout=20)
            assert p.returncode == 0, tails()
    finally:
        for p in procs:
            if p.poll() is None:
                p.terminate()
                with contextlib.suppress(subprocess.TimeoutExpired):
                    p.wait(timeout=5)
            if p.poll() is None:
                p.kill()
                p.wait()
        lan.down()
    ref = BenchSettings(tasks=("nav",), methods=("resilient",),
                        channel=ChannelSettings(loss=0.5), episodes=2)
    expected = json.loads(json.dumps(json_document(run_bench(ref))))
    for doc in docs:
        assert doc["settings"] == expected["settings"]
        assert doc["episodes"] == expected["episodes"]
    # Every copy crosses the bridge at least twice (sender -> router -> proxy, and the
    # delivery proxy -> router -> receiver: four port crossings); count two, header and
    # body only, in three runs.
    steps = make_task("nav", n_agents=4).n_steps
    copies = sum(e["wire_bytes_per_step"] * steps for e in expected["episodes"])
    assert crossed >= 3 * 2 * copies, (crossed, copies)
