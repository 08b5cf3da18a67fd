"""Hostile input against running roles: while a recorded lockstep run goes on, a Zenoh session
publishes random and malformed messages on every key some role subscribes to (random bytes,
bad magic, wrong version, truncated header, lengths that disagree, oversized and deeply
nested msgpack, unknown kinds, wrong episode ids, spoofed senders, exact replays of earlier
messages of the run, malformed frames and frames of hostile messages).  Every role keeps
running and exits cleanly, counts and logs its rejections by kind (published on
``ctl/rejected/<role>/<id>`` and kept in the recording), and the results equal the
in-process run.

Forgeries that are indistinguishable from genuine messages (a well-formed delivery on
``rx/N`` with the next sequence number, a stop signed as the environment) are not hostile
*input*: they are what the access-control list of docs/security.md is for.
"""

from __future__ import annotations

import json
import os
import subprocess
import threading
import time

import pytest
import zenoh
from deploy_helpers import (
    AGENTCOMM,
    drain,
    free_port,
    messages_of,
    reference,
    wait_port,
    zenoh_client,
)
from fuzzer import Fuzzer

from agentcomm.settings import ChannelSettings
from agentcomm.wire import COORDINATOR, ENVIRONMENT, decode_control

pytestmark = pytest.mark.net

AGENTS = ("0", "1", "2", "3")
#: Every key some role subscribes to (relative to agentcomm/<run>/), with its owner node.
KEYS = {
    **{f"ctl/{w}": ENVIRONMENT for w in ("start", "end", "stop", "load", "truth")},
    "ctl/rejected/agent/0": 0,
    **{f"obs/{a}": int(a) for a in AGENTS}, "obs/coordinator": COORDINATOR,
    **{f"rx/{a}": int(a) for a in AGENTS},
    **{f"tx/{a}": int(a) for a in AGENTS}, "tx/coordinator": COORDINATOR,
    **{f"act/{a}": int(a) for a in AGENTS},
}
ROLES = ["proxy", "coordinator"] + [f"agent{a}" for a in AGENTS] + ["env"]
#: The reporters of rejection counts, as ``ctl/rejected/<role>/<id>`` names them: those up
#: before the environment starts, then every role.
WAITING = {"proxy proxy", "coordinator coordinator", *(f"agent {a}" for a in AGENTS)}
REPORTERS = WAITING | {"env env"}


class Attack:
    """The hostile session: learns genuine messages for replay, then floods every key."""

    def __init__(self, ep: str, run: str, seed: int) -> None:
        self.run = run
        self.session = zenoh_client(ep)
        self.inflight: set[int] = set()
        self.fuzzer = Fuzzer(seed=seed, episodes_in_flight=lambda: sorted(self.inflight))
        self.reports: dict[str, dict] = {}
        self.sent = 0
        self.heard, self.last_heard = 0, time.monotonic()  # for a failure's message
        self.first_round = threading.Event()  # every kind has gone out on every key
        self.stop = threading.Event()
        base = f"agentcomm/{run}/"
        # Read from the flood thread through a ring buffer on Zenoh's side, remote samples
        # only: a Python callback would be a reader that, on a loaded host, holds back
        # every role publishing with BLOCK (tests/deploy/attackers.py), and the session's
        # own forgeries are nothing to learn from.
        self.sub = self.session.declare_subscriber(base + "**",
                                                   zenoh.handlers.RingChannel(4096),
                                                   allowed_origin=zenoh.Locality.REMOTE)
        self.pubs = {k: self.session.declare_publisher(base + k) for k in KEYS}
        self.thread = threading.Thread(target=self._flood, daemon=True)

    def listen(self) -> None:
        """Learn from what the ring buffer holds (its oldest samples are gone if it filled)."""
        for sample in drain(self.sub):
            self.heard += 1
            self.last_heard = time.monotonic()
            self._seen(sample)

    def _seen(self, sample) -> None:
        key = str(sample.key_expr).split(f"agentcomm/{self.run}/", 1)[1]
        data = sample.payload.to_bytes()
        try:
            messages = messages_of(data)
        except Exception:  # noqa: BLE001 - not ours, not valid: nothing to learn
            return
        for m in messages:
            self._learn(key, m)

    def _learn(self, key: str, data: bytes) -> None:
        if key.startswith("ctl/rejected/"):
            try:
                _, body = decode_control(data)
                self.reports[f"{body['role']} {body['id']}"] = body
            except Exception:  # noqa: BLE001 - our own garbage on that key
                pass
            return
        if key == "ctl/progress":
            try:
                _, body = decode_control(data)
                self.inflight = {e for e, _ in body.get("inflight", [])}
            except Exception:  # noqa: BLE001
                pass
        if key in KEYS:
            self.fuzzer.remember(key, data)

    def _put(self, key: str, which: str | None = None) -> None:
        _, payload = self.fuzzer.message(key, KEYS[key], which)
        self.pubs[key].put(payload)
        self.sent += 1

    def _flood(self) -> None:
        # Every kind on every key once, then random kinds on random keys until stopped.
        for which in Fuzzer.GENERATORS:
            for key in KEYS:
                self._put(key, which)
        self.first_round.set()
        keys = list(KEYS)
        rng = self.fuzzer.rng
        while not self.stop.wait(0.002):
            self.listen()
            # A replay needs a genuine message of its key to replay; most keys never carry
            # one, and a replay drawn on such a key falls back to random bytes, so how many
            # replays went out depended on timing.  A replay is aimed at a key that has one.
            which = rng.choice(Fuzzer.GENERATORS)
            if which == "_replay":
                ready = [k for k in keys if self.fuzzer.replays.get(k)]
                self._put(rng.choice(ready or keys), which)
            else:
                self._put(rng.choice(keys), which)

    def wait_reports(self, who: set[str], timeout: float = 60.0) -> None:
        """Wait until every role in ``who`` has published its rejection counts (proof that it
        is up and counting); a generous bound, only reached when something is wrong."""
        deadline = time.monotonic() + timeout
        while missing := sorted(w for w in who if w not in self.reports):
            if time.monotonic() > deadline:
                raise AssertionError(
                    f"no rejection report from {missing} within {timeout:g} s (the hostile "
                    f"session's thread {'runs' if self.thread.is_alive() else 'is gone'}, heard "
                    f"{self.heard} samples, the last "
                    f"{time.monotonic() - self.last_heard:.1f} s ago)")
            time.sleep(0.05)

    def close(self) -> None:
        self.stop.set()
        if self.thread.is_alive():
            self.thread.join(timeout=10)
        for p in self.pubs.values():
            p.undeclare()
        self.sub.undeclare()
        self.session.close()


def recorded_finals(rec, procs) -> dict[str, dict]:
    """The rejection counts in recording ``rec`` (``agentcomm info --json``), after checking
    that they are every role's final ones: each role hands them to the proxy as it exits and
    waits for the proxy's acknowledgement, so none may be missing."""
    info = subprocess.run(AGENTCOMM + ["info", str(rec), "--json"], capture_output=True,
                          text=True, timeout=60)
    assert info.returncode == 0, info.stderr
    recorded = json.loads(info.stdout)["rejections"]
    assert set(recorded) == REPORTERS, (sorted(recorded), procs.logs())
    not_final = sorted(w for w, r in recorded.items() if not r["final"])
    assert not not_final, (not_final, procs.logs())
    # And by the acknowledged hand-over, not by the published copy alone.
    for name in ROLES:
        assert "did not acknowledge" not in procs.log(name), procs.log(name)
    return recorded


@pytest.mark.parametrize("auth", ["run-key", "insecure"])
def test_every_role_survives_hostile_input_and_results_are_unchanged(auth, procs,
                                                                     tmp_path) -> None:
    """With a run key (issue 10) whatever the fuzzer makes without the key is rejected for
    its tag (``bad_tag``) once its header parses; only exact replays of genuine messages
    reach the protocol checks.  With --insecure every check is reached as before."""
    port = free_port()
    ep = f"tcp/127.0.0.1:{port}"
    procs.start("router", ["router", "--listen", ep])
    wait_port(port)
    run = procs.run_id("fuzz")
    common = ["--run", run, "--connect", ep, "--timeout", "20"]
    if auth == "insecure":
        common.append("--insecure")
    rec = tmp_path / "fuzz.mcap"
    procs.start("proxy", ["proxy", *common, "--loss", "0.3", "--record", str(rec)])
    procs.start("coordinator", ["coordinator", *common])
    for a in AGENTS:
        procs.start(f"agent{a}", ["agent", "--id", a, *common])
    attack = Attack(ep, run, seed=7)
    try:
        attack.thread.start()
        # The first round (every kind on every key) goes out, and every role started so far
        # counts rejections, before the run starts.
        assert attack.first_round.wait(60), "the hostile session could not publish"
        attack.wait_reports(WAITING)
        env = procs.start("env", ["env", *common, "--task", "nav", "--task", "cp", "--method",
                                  "resilient", "--episodes", "2", "--concurrency", "2",
                                  "--json"], stdout=subprocess.PIPE)
        out = procs.communicate("env", 150)
        for name in ROLES[:-1]:  # they exit on the environment's stop, final counts handed over
            procs.procs[name].wait(timeout=30)
    finally:
        attack.close()
    assert env.returncode == 0, procs.logs()
    doc = json.loads(out)
    want = reference("nav", "resilient", ChannelSettings(loss=0.3), 2) + \
        reference("cp", "resilient", ChannelSettings(loss=0.3), 2)
    assert sorted(doc["episodes"], key=lambda e: (e["task"], e["condition"], e["episode"])) \
        == sorted(want, key=lambda e: (e["task"], e["condition"], e["episode"]))
    # Every role kept running to the end and exited cleanly, logging its rejections.
    for name in ROLES[:-1]:
        assert procs.procs[name].wait(timeout=15) == 0, procs.log(name)
    made = attack.fuzzer.made
    assert attack.sent > 500
    for kind in ("random", "bad_magic", "bad_version", "truncated", "length", "oversized",
                 "nested", "msgpack", "bad_kind", "wrong_episode", "spoofed_sender",
                 "replay", "frame", "framed"):
        assert made.get(kind, 0) >= 10, (kind, made)
    # Counted by kind and published while the run went on (the roles up before the
    # environment, at least), the kinds adding up.
    reports = attack.reports
    assert set(reports) >= WAITING, sorted(reports)
    for who, body in reports.items():
        assert body["total"] == sum(body["counts"].values()) > 0, (who, body)
    # The recording holds every role's final counts (handed to the proxy and acknowledged
    # as each role exits), at least what was published before, and opens with info.
    recorded = recorded_finals(rec, procs)
    kinds = set()
    for who, r in recorded.items():
        assert r["total"] == sum(r["counts"].values()) > 0, (who, r)
        assert r["total"] >= reports.get(who, {}).get("total", 0), (who, r, reports.get(who))
        kinds |= set(r["counts"])
    expected = ("truncated", "bad_magic", "bad_version", "length", "oversized", "nested",
                "msgpack", "spoofed_sender", "replay", "frame")
    if auth == "run-key":  # structure first, then the tag; replays carry genuine tags
        expected = ("truncated", "bad_magic", "bad_version", "length", "oversized",
                    "bad_tag", "replay", "frame")
    else:
        assert "bad_tag" not in kinds, sorted(kinds)
    for kind in expected:
        assert kind in kinds, (kind, sorted(kinds))
    table = subprocess.run(AGENTCOMM + ["info", str(rec)], capture_output=True, text=True,
                           timeout=60, env={**os.environ, "COLUMNS": "200"})
    assert "rejected messages" in table.stdout and "proxy proxy" in table.stdout, table.stdout


def test_realtime_roles_survive_hostile_input(procs, tmp_path) -> None:
    """The realtime clock has no per-step sequence (copies are held on timers): the same
    flood must still stop no role and fail no run."""
    port = free_port()
    ep = f"tcp/127.0.0.1:{port}"
    procs.start("router", ["router", "--listen", ep])
    wait_port(port)
    run = procs.run_id("fuzzrt")
    common = ["--run", run, "--connect", ep, "--timeout", "20"]
    rec = tmp_path / "fuzzrt.mcap"
    procs.start("proxy", ["proxy", *common, "--loss", "0.3", "--latency-ms", "80", "--record",
                          str(rec)])
    procs.start("coordinator", ["coordinator", *common])
    for a in AGENTS:
        procs.start(f"agent{a}", ["agent", "--id", a, *common])
    attack = Attack(ep, run, seed=11)
    try:
        attack.thread.start()
        assert attack.first_round.wait(60), "the hostile session could not publish"
        attack.wait_reports(WAITING)
        env = procs.start("env", ["env", *common, "--task", "nav", "--method", "resilient",
                                  "--episodes", "1", "--concurrency", "2", "--clock",
                                  "realtime", "--json"], stdout=subprocess.PIPE)
        out = procs.communicate("env", 150)
        for name in ROLES[:-1]:
            procs.procs[name].wait(timeout=30)
    finally:
        attack.close()
    assert env.returncode == 0, procs.logs()
    doc = json.loads(out)
    assert len(doc["episodes"]) == 2
    for name in ROLES[:-1]:
        assert procs.procs[name].wait(timeout=15) == 0, procs.log(name)
    for who, r in recorded_finals(rec, procs).items():  # every role counted what it refused
        assert r["total"] == sum(r["counts"].values()) > 0, (who, r)
