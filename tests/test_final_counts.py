"""A role's final rejection counts, handed to the recorder as it exits (docs/decisions.md,
"Acknowledged final counts"): published, then asked of the proxy until its signed
acknowledgement names the role and the total.  No Zenoh session: the query is a stub, so
what is tested is what the role does with the replies."""

from __future__ import annotations

import asyncio
import logging

import pytest

from agentcomm.protocol import auth
from agentcomm.protocol.hostile import final_ack
from agentcomm.transport import runtime as runtime_mod
from agentcomm.transport.runtime import FINAL_TRIES, RoleConfig, Runtime
from agentcomm.wire import RejectKind

RUN = "rfinal"
KEY = f"agentcomm/{RUN}/ctl/rejected/agent/1"


def _agent(role: str = "agent", ident: str = "1") -> tuple[Runtime, auth.RoleKeys, list]:
    master, labels = auth.new_master(), auth.roster(3)
    rt = Runtime(RoleConfig(role=role, ident=ident, run=RUN,
                            auth=auth.derive_role_keys(master, auth.role_label(role, ident),
                                                       labels)))
    rt.session = object()  # type: ignore[assignment]  (what _put_now needs: not None)
    rt.frames = False
    put: list[tuple[str, bytes]] = []
    rt._put_now = lambda k, p: put.append((k, p))  # type: ignore[method-assign]
    for _ in range(3):
        rt.rejections.add("a replay", RejectKind.REPLAY)
    return rt, auth.derive_role_keys(master, "proxy", labels), put


def _exit(rt: Runtime, answer, monkeypatch) -> tuple[list, list[str]]:
    """Run the role's final hand-over with ``answer(key, payload)`` as the recorder."""
    asked: list[tuple[str, bytes]] = []
    logs: list[str] = []
    monkeypatch.setattr(runtime_mod, "log",
                        lambda label, msg, level=logging.INFO: logs.append(msg))

    def ask(key: str, payload: bytes, timeout: float) -> list[tuple[bool, bytes]]:
        asked.append((key, payload))
        return answer(key, payload)

    rt._ask = ask  # type: ignore[method-assign]

    async def main() -> None:
        rt.loop = asyncio.get_running_loop()
        await rt._send_final_rejections()

    asyncio.run(main())
    return asked, logs


def _ack(proxy: auth.RoleKeys, total: int = 3, key: str = KEY) -> bytes:
    suffix = key.split(f"agentcomm/{RUN}/", 1)[1]
    return proxy.seal(key, suffix + "/ack", final_ack("agent", "1", total))


def test_the_final_counts_are_published_and_asked_once_when_acknowledged(monkeypatch) -> None:
    rt, proxy, put = _agent()
    asked, logs = _exit(rt, lambda k, p: [(True, _ack(proxy))], monkeypatch)
    assert [k for k, _ in put] == [KEY] and [k for k, _ in asked] == [KEY]
    assert asked[0][1] == put[0][1]  # the same sealed report both ways
    assert not logs


@pytest.mark.parametrize("case, why", [
    ("none", "no recorder answered"),
    ("refused", "refused: refused: bad tag"),
    # Signed by the proxy, but for another total, or for another role's report.
    ("wrong total", "total 2, not agent 1 3"),
    ("other role", "bad tag"),
    # The report itself echoed back (by a stranger's queryable).
    ("echo", "bad tag"),
])
def test_a_final_report_without_a_true_acknowledgement_is_asked_again_then_logged(
        case, why, monkeypatch) -> None:
    rt, proxy, _ = _agent()
    other = f"agentcomm/{RUN}/ctl/rejected/agent/2"
    replies = {"none": [], "refused": [(False, b"refused: bad tag")],
               "wrong total": [(True, _ack(proxy, total=2))],
               "other role": [(True, proxy.seal(other, "ctl/rejected/agent/2/ack",
                                                final_ack("agent", "1", 3)))]}
    asked, logs = _exit(rt, lambda k, p: [(True, p)] if case == "echo" else replies[case],
                        monkeypatch)
    assert len(asked) == FINAL_TRIES
    assert len(logs) == 1 and "did not acknowledge the final rejection counts (3)" in logs[0]
    assert why in logs[0], logs[0]


def test_a_good_acknowledgement_among_bad_replies_is_enough(monkeypatch) -> None:
    rt, proxy, _ = _agent()
    asked, logs = _exit(rt, lambda k, p: [(True, b"junk"), (True, _ack(proxy))], monkeypatch)
    assert len(asked) == 1 and not logs


@pytest.mark.parametrize("role, ident", [("proxy", "proxy"), ("up", "up")])
def test_the_recorder_and_the_supervisor_only_publish_their_final_counts(
        role, ident, monkeypatch) -> None:
    rt, _, put = _agent(role, ident)
    asked, logs = _exit(rt, lambda k, p: [], monkeypatch)
    assert [k for k, _ in put] == [f"agentcomm/{RUN}/ctl/rejected/{role}/{ident}"]
    assert not asked and not logs


def test_a_role_stopped_by_a_signal_does_not_wait_for_the_recorder(monkeypatch) -> None:
    rt, _, put = _agent()
    rt.interrupted = "SIGINT"
    asked, logs = _exit(rt, lambda k, p: [], monkeypatch)
    assert len(put) == 1 and not asked and not logs
