"""Multi-host runs for real: router, proxy, environment + coordinator, and the four agents in
four Linux network namespaces joined by a bridge (the bridge lives in a fifth namespace, so
nothing touches this machine's interfaces; the addresses, 10.78.<n>.0/24, exist only inside
them).  Once with explicit ``--connect`` endpoints, once with multicast scouting only (no
role is told where any other is: each listens on an ephemeral port of its host).  Both
give the in-process results.  Skipped, with the reason, where namespaces cannot be made
(not root, no iproute2, no CAP_NET_ADMIN in a container)."""

from __future__ import annotations

import json
import os
import shutil
import subprocess

import pytest
from deploy_helpers import reference

from agentcomm.settings import ChannelSettings

pytestmark = [pytest.mark.net, pytest.mark.slow]

HOSTS = ("router", "proxy", "envhost", "agents")


def _ip(*args: str) -> None:
    r = subprocess.run(["ip", *args], capture_output=True, text=True, timeout=10)
    if r.returncode != 0:
        raise RuntimeError(f"ip {' '.join(args)}: {r.stderr.strip()}")


def namespaces_unavailable() -> str | None:
    if shutil.which("ip") is None:
        return "the `ip` command (iproute2) is not installed"
    if os.geteuid() != 0:
        return "making network namespaces needs root (CAP_NET_ADMIN)"
    probe = f"acdprobe{os.getpid()}"
    r = subprocess.run(["ip", "netns", "add", probe], capture_output=True, text=True)
    if r.returncode != 0:
        return f"`ip netns add` fails here: {r.stderr.strip()}"
    subprocess.run(["ip", "netns", "del", probe], capture_output=True)
    return None


class Hosts:
    """Four namespaces, one veth each into a bridge namespace; ``addr[host]`` is its IPv4
    address; multicast is routed to the veth (for scouting)."""

    def __init__(self) -> None:
        tag = os.getpid() % 10000
        self.subnet = 20 + os.getpid() % 200
        self.bridge = f"acd{tag}br"
        self.ns = {h: f"acd{tag}{h}" for h in HOSTS}
        self.addr = {h: f"10.78.{self.subnet}.{i + 1}" for i, h in enumerate(HOSTS)}
        self.made: list[str] = []

    def __enter__(self) -> Hosts:
        try:
            _ip("netns", "add", self.bridge)
            self.made.append(self.bridge)
            _ip("-n", self.bridge, "link", "add", "br0", "type", "bridge")
            _ip("-n", self.bridge, "link", "set", "br0", "up")
            for i, h in enumerate(HOSTS):
                ns = self.ns[h]
                _ip("netns", "add", ns)
                self.made.append(ns)
                _ip("-n", self.bridge, "link", "add", f"p{i}", "type", "veth", "peer", "name",
                    "eth0", "netns", ns)
                _ip("-n", self.bridge, "link", "set", f"p{i}", "master", "br0")
                _ip("-n", self.bridge, "link", "set", f"p{i}", "up")
                _ip("-n", ns, "addr", "add", f"{self.addr[h]}/24", "dev", "eth0")
                _ip("-n", ns, "link", "set", "eth0", "up")
                _ip("-n", ns, "link", "set", "lo", "up")
                _ip("-n", ns, "route", "add", "224.0.0.0/4", "dev", "eth0")
        except BaseException:
            self.__exit__()
            raise
        return self

    def __exit__(self, *exc) -> None:
        for ns in reversed(self.made):
            subprocess.run(["ip", "netns", "del", ns], capture_output=True, timeout=10)
        self.made.clear()

    def prefix(self, host: str) -> list[str]:
        return ["ip", "netns", "exec", self.ns[host]]


@pytest.fixture(scope="module")
def expected():
    return reference("nav", "resilient", ChannelSettings(loss=0.4), 2)


@pytest.mark.parametrize("discovery", ["connect", "multicast"])
def test_roles_on_four_hosts_equal_in_process(discovery, procs, expected) -> None:
    why = namespaces_unavailable()
    if why:
        pytest.skip(f"multi-host test needs network namespaces: {why}")
    run = procs.run_id(discovery[:5])
    with Hosts() as hosts:
        listen = f"tcp/{hosts.addr['router']}:7447"
        # multicast: no endpoint at all, roles find each other by scouting (each then
        # listens on an ephemeral port of its host by itself).
        reach = ["--connect", listen] if discovery == "connect" else ["--multicast"]
        common = ["--run", run, "--timeout", "30", *reach]
        procs.start("router", ["router", "--listen", listen]
                    + (["--multicast"] if discovery == "multicast" else []),
                    prefix=hosts.prefix("router"))
        procs.start("proxy", ["proxy", *common, "--loss", "0.4"], prefix=hosts.prefix("proxy"))
        procs.start("coordinator", ["coordinator", *common], prefix=hosts.prefix("envhost"))
        for a in range(4):
            procs.start(f"agent{a}", ["agent", "--id", str(a), *common],
                        prefix=hosts.prefix("agents"))
        env = procs.start("env", ["env", *common, "--task", "nav", "--method", "resilient",
                                  "--episodes", "2", "--json"], prefix=hosts.prefix("envhost"),
                          stdout=subprocess.PIPE)
        out = procs.communicate("env", 120)
        assert env.returncode == 0, procs.logs()
        for name in ["proxy", "coordinator"] + [f"agent{a}" for a in range(4)]:
            assert procs.procs[name].wait(timeout=15) == 0, procs.log(name)
        procs.close()  # every process out of the namespaces before they go
    doc = json.loads(out)
    assert doc["episodes"] == expected
