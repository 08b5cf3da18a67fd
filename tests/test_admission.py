"""Tests of the pure checks of issue 10: starts only of the published plan, and network text
made printable."""

from __future__ import annotations

from dataclasses import replace

import pytest

from agentcomm.bench.conditions import BenchSettings
from agentcomm.protocol.admission import PlanGate
from agentcomm.protocol.plan import plan_episodes
from agentcomm.protocol.text import printable
from agentcomm.settings import ChannelSettings


def _plan(nonce: str = "n1", **kw):
    settings = BenchSettings(tasks=("nav",), methods=("resilient",),
                             channel=ChannelSettings(loss=0.3), episodes=2, seed=42,
                             n_agents=4, **kw)
    return settings, {"settings": settings.to_dict(), "clock": "lockstep", "truth": False,
                      "nonce": nonce}


def test_only_planned_specs_are_admitted() -> None:
    settings, body = _plan()
    gate = PlanGate()
    assert not gate.ready
    assert gate.publish(body) is True and gate.ready
    assert gate.publish(body) is False  # the same plan again (a late role's copy)
    planned = plan_episodes(settings)
    for p in planned:
        assert gate.problem(p.spec) is None
    spec = planned[1].spec
    # Another seed, another loss, another method: not in the plan.
    for forged in (replace(spec, seed=spec.seed + 1),
                   replace(spec, settings=replace(spec.settings, loss=1.0)),
                   replace(spec, method="full")):
        assert "not in the published plan" in gate.problem(forged)
    # A retry of a failed attempt runs under episode + k x total.
    assert gate.problem(replace(spec, episode=spec.episode + 3 * len(planned))) is None


def test_a_new_nonce_is_a_new_run() -> None:
    _, body = _plan("first")
    gate = PlanGate()
    gate.publish(body)
    assert gate.publish({**body, "nonce": "second"}) is True


def test_network_text_is_printable() -> None:
    text = "ok \x1b[31mred\x1b]0;title\x07 \u202eevil\nnext\r\x00 é ü"
    out = printable(text)
    assert out.isprintable()
    assert "\\x1b[31mred" in out and "\\u202e" in out and "\\x0a" in out and "é ü" in out
    assert printable("plain text") == "plain text"
    assert printable("x" * 5000, limit=10) == "x" * 10 + "..."
    assert printable(123) == "123"


def test_rejections_of_issue_10_have_their_own_kinds() -> None:
    """A forged message is refused with the kind its error carries (never read from the
    text), and the kinds keep the names under which their counts are published."""
    from test_auth import keys, stop

    from agentcomm.protocol.auth import AuthError
    from agentcomm.wire import RejectKind
    msg = bytearray(stop())
    msg[2] = 2  # claims to be authenticated, with a trailer of garbage
    forged = bytes(msg) + bytes((1,)) + b"\xff\xff" + bytes(16)
    with pytest.raises(AuthError) as err:
        keys("proxy").open("agentcomm/r/ctl/stop", "ctl/stop", forged)
    assert err.value.kind is RejectKind.BAD_TAG
    assert (RejectKind.BAD_TAG.value, RejectKind.NOT_PLANNED.value,
            RejectKind.FAKE_TOKEN.value) == ("bad_tag", "not_planned", "fake_token")
