"""``agentcomm bridge`` between real zenoh-python applications, each a separate process, with
routers the test starts on free loopback ports (multicast scouting off).

The decisions are seeded, so the samples a subscriber receives are compared exactly with the
pure rule's decisions (agentcomm/protocol/relay.py) on the same stream; delays are wall-clock
and only checked from below (the bridge never delivers early).  Throughput and added delay are
measured in benchmarks/bridge_speed.py, not asserted.
"""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
from bridge_net import Procs

from agentcomm.protocol.relay import A_TO_B, RuleGroup, decisions_for
from agentcomm.record.bridge import samples
from agentcomm.settings import ChannelSettings
from agentcomm.transport.link import keyexpr_matches

N = 1000


def _data(received: list[dict], key: str = "data/x") -> list[dict]:
    return [r for r in received if r["key"] == key and r["kind"].endswith("PUT")]


def test_loss_and_bursts_are_the_rules_decisions_exactly(tmp_path):
    rec = tmp_path / "bridge.mcap"
    with Procs() as ps:
        a, b = ps.routers(2)
        br = ps.bridge("--side-a", a, "--side-b", b, "--seed", "7", "--record", str(rec),
                       "--impair", "data/**", "--loss", "0.3", "--burst", "0.9", ready=False)
        sub = ps.app("sub", b, "data/**", "--token", "ready/sub", ready=False)
        ps.bridge_ready(br)
        ps.wait_ready(sub)
        pub = ps.app("pub", a, "data/x", str(N), "--wait-token", "ready/sub", "--delete",
                     ready=False)
        assert ps.result(pub)["sent"] == N
        got = ps.result(sub)
        counts = ps.stop_bridge(br)
    assert got["done"]
    rows = _data(got["received"])
    # the pure rule on the same stream: N puts then one delete on data/x
    ch = ChannelSettings(loss=0.3, burst=0.9)
    ds = decisions_for([RuleGroup("data/**", ch)], 7, keyexpr_matches, A_TO_B, "data/x",
                       [16] * N + [0])
    want = [d.index for d in ds[:N] if d.delivered]
    assert [r["index"] for r in rows] == want          # exactly the rule's set, in order
    dropped = np.array([not d.delivered for d in ds[:N]])
    assert 0.2 < dropped.mean() < 0.4                  # a fixed number: the stream is seeded
    # attachments, encodings and the delete kind are kept
    assert all(bytes.fromhex(r["attachment"]) == f"att-{r['index']}".encode() for r in rows)
    assert {r["encoding"] for r in rows} == {"application/x-test"}
    deletes = [r for r in got["received"] if r["kind"].endswith("DELETE")]
    assert len(deletes) == int(ds[N].delivered)
    if deletes:
        assert bytes.fromhex(deletes[0]["attachment"]) == b"gone"
    assert counts["dropped"] == sum(not d.delivered for d in ds)
    # the recording: per key sent, delivered, dropped
    out = subprocess.run([sys.executable, "-m", "agentcomm.cli", "info", str(rec), "--json"],
                         capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stderr
    keys = {(k["direction"], k["key"]): k for k in json.loads(out.stdout)["keys"]}
    k = keys[(A_TO_B, "data/x")]
    assert k["sent"] == N + 1 and k["delivered"] == len(rows) + len(deletes)
    assert k["dropped"] == {"loss": int(sum(not d.delivered for d in ds))}
    from typer.testing import CliRunner

    from agentcomm.cli import app
    table = CliRunner().invoke(app, ["info", str(rec)], env={"COLUMNS": "200"})
    assert table.exit_code == 0, table.output
    assert "data/x" in table.stdout and f"loss {k['dropped']['loss']}" in table.stdout


def test_latency_is_never_shorter_than_configured():
    with Procs() as ps:
        a, b = ps.routers(2)
        sub = ps.app("sub", b, "data/**", "--token", "ready/sub", "--linger", "1.5",
                     ready=False)
        br = ps.bridge("--side-a", a, "--side-b", b,
                       "--impair", "data/**", "--latency-ms", "60", "--jitter-ms", "10")
        ps.wait_ready(sub)
        pub = ps.app("pub", a, "data/x", "100", "--interval-ms", "5", "--wait-token",
                     "ready/sub", ready=False)
        ps.result(pub)
        got = ps.result(sub)
        ps.stop_bridge(br)
    rows = _data(got["received"])
    assert len(rows) == 100
    ds = decisions_for([RuleGroup("data/**", ChannelSettings(latency_ms=60, jitter_ms=10))], 0,
                       keyexpr_matches, A_TO_B, "data/x", [16] * 100)
    for r in rows:
        planned = ds[r["index"]].delay_ms
        assert (r["recv_ns"] - r["sent_ns"]) / 1e6 >= planned - 2.0   # never early
    # every sample arrives (jitter may reorder them, as netem's does)
    assert sorted(r["index"] for r in rows) == list(range(100))


def test_queryable_on_b_answers_a_get_from_a():
    with Procs() as ps:
        a, b = ps.routers(2)
        br = ps.bridge("--side-a", a, "--side-b", b, "--impair", "data/**", "--loss", "0.5",
                       ready=False)
        q = ps.app("queryable", b, "svc/**", "--token", "ready/svc", ready=False)
        back = ps.app("sub", a, "back/**", "--token", "ready/back", ready=False)
        ps.bridge_ready(br)
        ps.wait_ready(q)
        ps.wait_ready(back)
        get = ps.app("get", a, "svc/echo?x=1", "--wait-token", "ready/svc", ready=False)
        # and samples the other way, B -> A (unmatched keys pass unimpaired)
        pub = ps.app("pub", b, "back/y", "50", "--wait-token", "ready/back", ready=False)
        replies = ps.result(get)["replies"]
        ps.result(pub)
        got_back = ps.result(back)
        counts = ps.stop_bridge(br)
    assert [r["index"] for r in _data(got_back["received"], "back/y")] == list(range(50))
    assert replies == [{"key": "svc/echo", "payload": "answer:x=1", "encoding": "text/plain",
                        "attachment": "qatt"}]
    assert counts["queries"] == 1 and counts["replies"] == 1 and counts["tokens"] >= 1


def test_two_bridges_in_a_row_forward_once_and_never_back():
    n = 300
    with Procs() as ps:
        a, b, c = ps.routers(3)
        b1 = ps.bridge("--side-a", a, "--side-b", b, ready=False)
        b2 = ps.bridge("--side-a", b, "--side-b", c, ready=False)
        echo = ps.app("sub", a, "data/**", "--linger", "1.0", ready=False)  # sees any echo
        mid = ps.app("sub", b, "data/**", "--linger", "1.0", ready=False)
        far = ps.app("sub", c, "data/**", "--token", "ready/far", "--linger", "1.0",
                     ready=False)
        ps.bridge_ready(b1)
        ps.bridge_ready(b2)
        for p in (echo, mid, far):
            ps.wait_ready(p)
        pub = ps.app("pub", a, "data/x", str(n), "--wait-token", "ready/far", ready=False)
        ps.result(pub)
        got_far, got_mid, got_echo = ps.result(far), ps.result(mid), ps.result(echo)
        c1, c2 = ps.stop_bridge(b1), ps.stop_bridge(b2)
    assert [r["index"] for r in _data(got_far["received"])] == list(range(n))
    assert [r["index"] for r in _data(got_mid["received"])] == list(range(n))
    # the publisher's own router hears its n samples once, and nothing comes back
    assert [r["index"] for r in _data(got_echo["received"])] == list(range(n))
    # each bridge forwarded the n samples and ctl/done once: no storm
    assert c1["forwarded"] == n + 1 and c2["forwarded"] == n + 1


def test_one_router_two_namespaces():
    n = 200
    with Procs() as ps:
        r = ps.router()
        br = ps.bridge("--side-a", r, "--side-b", r, "--namespace-a", "robot",
                       "--namespace-b", "base", ready=False)
        raw = ps.app("sub", r, "**", "--done", "base/ctl/done", "--linger", "1.0",
                     ready=False)                                  # sees both namespaces
        sub = ps.app("sub", r, "data/**", "--ns", "base", "--token", "ready/sub",
                     "--linger", "1.0", ready=False)
        ps.bridge_ready(br)
        ps.wait_ready(raw)
        ps.wait_ready(sub)
        pub = ps.app("pub", r, "data/x", str(n), "--ns", "robot", "--wait-token", "ready/sub",
                     ready=False)
        ps.result(pub)
        got, seen = ps.result(sub), ps.result(raw)
        counts = ps.stop_bridge(br)
    assert [x["index"] for x in _data(got["received"])] == list(range(n))
    on_router = [x for x in seen["received"] if x["kind"].endswith("PUT")]
    assert {x["key"] for x in on_router} >= {"robot/data/x", "base/data/x"}
    assert sum(x["key"] == "base/data/x" for x in on_router) == n    # forwarded once
    assert counts["forwarded"] == n + 1


def test_bad_flags_exit_2_with_one_line():
    from typer.testing import CliRunner

    from agentcomm.cli import app
    for args, words in (
        (["--side-a", "tcp/127.0.0.1:1", "--side-b", "tcp/127.0.0.1:1"], "namespace"),
        (["--side-a", "tcp/127.0.0.1:1", "--side-b", "tcp/127.0.0.1:2", "--loss", "0.1"],
         "--impair"),
        (["--side-a", "tcp/127.0.0.1:1", "--side-b", "tcp/127.0.0.1:2", "--impair", "a/**",
          "--duplicate", "0.1"], "unrecognized"),
        (["--side-a", "tcp/127.0.0.1:1", "--side-b", "tcp/127.0.0.1:2", "--impair", "a/**",
          "--loss", "2"], "--loss"),
        (["--side-a", "tcp/127.0.0.1:1", "--side-b", "tcp/127.0.0.1:2", "--impair", "a/**",
          "--rate-kbps", "1", "--rate-bps", "1"], "not both"),
        (["--side-a", "127.0.0.1:1", "--side-b", "tcp/127.0.0.1:2"], "PROTO/ADDRESS"),
    ):
        r = CliRunner().invoke(app, ["bridge", *args], env={"COLUMNS": "200"})
        assert r.exit_code == 2, (args, r.output)
        assert words in r.stderr and r.stderr.count("error:") == 1, r.stderr


def test_rate_queue_paces_and_drops_tail_as_recorded(tmp_path):
    # 4 000 bits each at 80 kbit/s: 50 ms per sample, 10 samples fill the queue; the 120 come
    # faster than 1 per 50 ms unless the publisher takes over 5 s (so drops are certain)
    n, size, rate_bps = 120, 500, 80_000.0
    rec = tmp_path / "rate.mcap"
    with Procs() as ps:
        a, b = ps.routers(2)
        br = ps.bridge("--side-a", a, "--side-b", b, "--record", str(rec), "--record-payload",
                       "--impair", "data/**", "--rate-bps", str(rate_bps),
                       "--queue-bytes", "5000", ready=False)
        sub = ps.app("sub", b, "data/**", "--token", "ready/sub", "--linger", "2.0",
                     ready=False)
        ps.bridge_ready(br)
        ps.wait_ready(sub)
        pub = ps.app("pub", a, "data/x", str(n), "--size", str(size), "--wait-token",
                     "ready/sub", ready=False)
        ps.result(pub)
        got = ps.result(sub)
        ps.stop_bridge(br)
    from agentcomm.record.bridge import samples
    recorded = [s for s in samples(rec) if s["key"] == "data/x"]
    rows = _data(got["received"])
    delivered = sorted(s["index"] for s in recorded if s["decision"] == "delivered")
    # what arrived is exactly what the bridge recorded as delivered; the rest hit the full queue
    assert [r["index"] for r in rows] == delivered
    assert {s["decision"] for s in recorded} <= {"delivered", "queue"}
    assert len(recorded) == n and len(delivered) < n          # 120 x 500 B >> 5 000 B queued
    from agentcomm.record.bridge import payloads as recorded_payloads
    payloads = [b for _, b in recorded_payloads(rec)]         # base64 in JSON: exact bytes
    assert len(payloads) == len(list(samples(rec)))           # --record-payload: every sample
    # (a dropped sample is recorded on arrival, a delivered one when sent: sort)
    assert sorted(int.from_bytes(p[:8], "little") for p in payloads if len(p) == size) == list(
        range(n))
    # never faster than the rate: k deliveries take at least (k - 1) x 10 ms (less 1 ms steps)
    t = sorted(r["recv_ns"] for r in rows)
    per_sample_ms = size * 8 / rate_bps * 1000.0
    assert (t[-1] - t[0]) / 1e6 >= (len(t) - 1) * per_sample_ms - len(t) * 1.0 - 5.0


def test_a_recording_of_real_traffic_through_info_inspect_and_analyze(tmp_path):
    """One key always lost, one with a fixed delay: what info, inspect and analyze (--json and
    --plot) say about the bridge's recording of two real publishers."""
    n_lost, n_slow = 80, 120
    rec = tmp_path / "real.mcap"
    with Procs() as ps:
        a, b = ps.routers(2)
        br = ps.bridge("--side-a", a, "--side-b", b, "--record", str(rec),
                       "--impair", "data/lost", "--loss", "1.0",
                       "--impair", "data/slow", "--latency-ms", "40", ready=False)
        ps.bridge_ready(br)
        # the lost key first, with nobody on B yet: its publisher waits for a matching
        # subscriber (the bridge's) and has ended, its samples at router A, before anything
        # else starts.  The subscriber then ends with the slow key's ctl/done, which the
        # bridge saw after every sample of both (in order on its one link to router A).
        lost = ps.app("pub", a, "data/lost", str(n_lost), ready=False)
        assert ps.result(lost)["sent"] == n_lost
        sub = ps.app("sub", b, "data/**", "--token", "ready/sub", "--linger", "0.5",
                     ready=False)
        ps.wait_ready(sub)
        slow = ps.app("pub", a, "data/slow", str(n_slow), "--wait-token", "ready/sub",
                      ready=False)
        assert ps.result(slow)["sent"] == n_slow
        got = ps.result(sub)
        counts = ps.stop_bridge(br)                   # drains what is still due (40 ms)
    assert got["done"]
    assert _data(got["received"], "data/lost") == []
    from typer.testing import CliRunner

    from agentcomm.cli import app
    runner = CliRunner()
    res = runner.invoke(app, ["analyze", str(rec), "--json", "--plot", "--plot-dir",
                              str(tmp_path / "plots")])
    assert res.exit_code == 0, res.output
    doc = json.loads(res.stdout)
    keys = {k["key"]: k for k in doc["keys"]}
    k = keys["data/lost"]
    assert (k["sent"], k["delivered"], k["dropped"]) == (n_lost, 0, {"loss": n_lost})
    assert k["loss_bursts"]["max"] == n_lost and k["measured_ms"] is None
    k = keys["data/slow"]
    assert (k["sent"], k["delivered"], k["delayed"], k["unsent"]) == (n_slow,) * 3 + (0,)
    assert k["planned_ms"]["p50"] == 40.0 and k["planned_ms"]["max"] == 40.0
    assert k["measured_ms"]["p50"] >= 40.0 - 1.0          # a timer never fires early by more
    # the fidelity monitor: lateness = measured - intended, late ones counted, whatever load
    lat = [s["lateness_ms"] for s in samples(rec) if "lateness_ms" in s]
    assert doc["fidelity"]["events"] == len(lat) == counts["forwarded"]
    assert doc["fidelity"]["late"] == sum(v > doc["fidelity"]["tolerance_ms"] for v in lat)
    assert doc["plots"] == [str(tmp_path / "plots" / "timeline.png")]
    assert (tmp_path / "plots" / "timeline.png").stat().st_size > 10_000
    info = json.loads(runner.invoke(app, ["info", str(rec), "--json"]).stdout)
    assert info["keys"] == doc["keys"]
    rows = runner.invoke(app, ["inspect", str(rec), "--key", "data/*", "--event", "dropped",
                               "--format", "ndjson"]).stdout.splitlines()
    assert sorted(json.loads(r)["index"] for r in rows) == list(range(n_lost))
    assert {json.loads(r)["key"] for r in rows} == {"data/lost"}
    from foxglove_check import check_file
    assert set(check_file(rec)) == {"/agentcomm/bridge/sample"}
