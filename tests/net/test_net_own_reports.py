"""The proxy records the other roles' rejection reports, not its own: a report it signed for
the others fails its own check, so hearing it would count one rejection per report, each
published by the next (a count that grew by one a second for as long as the run went on)."""

from __future__ import annotations

import asyncio

import pytest

from agentcomm.protocol import auth
from agentcomm.protocol.hostile import RejectLedger, rejection_report
from agentcomm.transport.runtime import RoleConfig, Runtime
from agentcomm.transport.session import Endpoints, endpoints, free_port, open_session
from agentcomm.wire import RejectKind

pytestmark = pytest.mark.net

RUN = "rownreports"


@pytest.mark.parametrize("remote_only, counted", [(True, 1), (False, 2)])
def test_a_role_does_not_check_its_own_reports_when_it_hears_remote_only(
        remote_only: bool, counted: int) -> None:
    master, labels = auth.new_master(), auth.roster(2)
    ep = f"tcp/127.0.0.1:{free_port()}"
    agent = auth.derive_role_keys(master, "agent-0", labels)
    config = RoleConfig(role="proxy", ident="proxy", run=RUN, timeout=30,
                        endpoints=Endpoints(mode="peer", listen=(ep,)),
                        auth=auth.derive_role_keys(master, "proxy", labels))

    async def main() -> tuple[int, list[str]]:
        async with Runtime(config) as rt:
            heard: list[str] = []
            came = asyncio.Event()

            def on_report(k: str, _m: bytes) -> None:
                heard.append(k)
                came.set()

            rt.subscribe(rt.keys.ctl("rejected/**"), on_report, remote_only=remote_only)
            other = open_session(endpoints(None, [ep], mode="client"))
            try:
                rt.reject("a first one", RejectKind.OTHER)
                rt.publish_rejections()  # its own report (delivered locally within the put)
                rt.flush()
                # Then a genuine one of agent 0: once it is in, the own one, put before it,
                # has been handled too, whatever came of it.
                key = rt.keys.ctl("rejected/agent/0")
                other.put(key, agent.seal(key, "ctl/rejected/agent/0", rejection_report(
                    "agent", "0", 1, RejectLedger())))
                await rt.wait(came, 30, "agent 0's report")  # a bound, reached on failure
            finally:
                other.close()
            return rt.rejections.total, heard

    total, heard = asyncio.run(main())
    assert heard == [f"agentcomm/{RUN}/ctl/rejected/agent/0"]
    assert total == counted
