"""Rejection kinds are carried by the errors that refuse a message (agentcomm.wire.RejectKind),
never read from their text: each hostile message of the fuzzer is refused with its own kind."""

from __future__ import annotations

import pytest
from fuzzer import Fuzzer

from agentcomm.protocol.framing import is_frame, unpack_frame
from agentcomm.protocol.hostile import (
    RejectLedger,
    ack_problem,
    check_final_report,
    check_stop,
    final_ack,
    kind_of,
    rejection_report,
)
from agentcomm.protocol.lockstep import ProtocolError
from agentcomm.wire import (
    COORDINATOR,
    ENVIRONMENT,
    Kind,
    RejectKind,
    WireError,
    decode_control,
    encode_control,
)

#: Fuzzer generators whose messages are refused by decoding alone, and the kind they get.
DECODING = {"_bad_magic": RejectKind.BAD_MAGIC, "_bad_version": RejectKind.BAD_VERSION,
            "_truncated": RejectKind.TRUNCATED, "_length": RejectKind.LENGTH,
            "_oversized": RejectKind.OVERSIZED,
            # 4 billion elements announced in 5 bytes: msgpack refuses it (a plain ValueError,
            # like incomplete input, so it counts as a msgpack rejection).
            "_huge_array": RejectKind.MSGPACK,
            "_nested": RejectKind.NESTED, "_bad_kind": RejectKind.BAD_KIND,
            "_bad_frame": RejectKind.FRAME}


def _decode(payload: bytes) -> None:
    for m in unpack_frame(payload) if is_frame(payload) else [payload]:
        decode_control(m)


@pytest.mark.parametrize("generator", list(DECODING))
def test_each_malformed_message_is_refused_with_its_kind(generator: str) -> None:
    fuzz = Fuzzer(seed=3)
    for _ in range(30):
        _, payload = fuzz.message("agentcomm/r/ctl/start", ENVIRONMENT, generator)
        with pytest.raises(WireError) as err:
            _decode(payload)
        want = DECODING[generator]
        got = err.value.kind
        # A frame whose length prefix runs past its end is truncated, not malformed.
        assert got == want or (want is RejectKind.FRAME and got is RejectKind.TRUNCATED), \
            (generator, got, str(err.value))


def test_bodies_that_are_not_msgpack_are_msgpack_rejections() -> None:
    fuzz = Fuzzer(seed=5)
    kinds = set()
    for _ in range(40):
        _, payload = fuzz.message("agentcomm/r/obs/0", 0, "_msgpack")
        try:
            _decode(payload)
        except WireError as exc:
            kinds.add(exc.kind)
    assert RejectKind.MSGPACK in kinds and kinds <= {RejectKind.MSGPACK, RejectKind.BAD_BODY}


def test_a_stop_must_come_from_the_environment_for_episode_zero() -> None:
    def stop(sender: int, episode: int) -> bytes:
        return encode_control(Kind.CONTROL, sender=sender, receiver=0xFFFF, stamp=0,
                              episode=episode, body={})

    check_stop(stop(ENVIRONMENT, 0))  # genuine: no error
    with pytest.raises(ProtocolError) as err:
        check_stop(stop(COORDINATOR, 0))
    assert err.value.kind is RejectKind.SPOOFED_SENDER
    with pytest.raises(ProtocolError) as err:
        check_stop(stop(ENVIRONMENT, 9))
    assert err.value.kind is RejectKind.WRONG_EPISODE
    with pytest.raises(WireError) as err:
        check_stop(b"AC")
    assert err.value.kind is RejectKind.TRUNCATED


def test_the_ledger_counts_by_the_kind_given_whatever_the_reason_says() -> None:
    ledger = RejectLedger()
    ledger.add("a message saying 'bad magic' in words", RejectKind.REPLAY)
    ledger.add("anything", kind_of(KeyError("a")))
    ledger.add("anything", kind_of(ProtocolError("x", RejectKind.WRONG_STEP)))
    assert ledger.counts == {"replay": 1, "bad_body": 1, "wrong_step": 1}
    assert ledger.total == 3 and ledger.report()["last"]["replay"].startswith("a message")


@pytest.mark.parametrize("prefix", ["", "agentcomm/r/"])
def test_a_spoofed_message_never_comes_from_its_keys_own_source(prefix: str) -> None:
    """Short keys (``tx/0``, as the deploy test names them) and full ones alike: a "spoofed"
    copy on ``tx/K`` or action on ``act/K`` is from another node than K, and spoofed control
    is never from the environment or the proxy.  Were it from K, an unauthenticated run would
    have to take it as genuine (it did: an END_OF_STEP of the coordinator for step 0 on
    ``tx/coordinator``, ahead of the real one, emptied an episode)."""
    from agentcomm.wire import Header
    fuzz = Fuzzer(seed=11, episodes_in_flight=lambda: (0, 1))
    for key, node in (("tx/0", 0), ("tx/1", 1), ("tx/coordinator", COORDINATOR),
                      ("act/1", 1), ("obs/0", 0), ("ctl/start", ENVIRONMENT),
                      ("ctl/rejected/agent/0", 0)):
        for _ in range(60):
            _, payload = fuzz.message(prefix + key, node, "_spoofed")
            header = Header.unpack(payload)
            if key.startswith(("tx/", "act/")):
                assert header.sender != node, (key, header)
                assert (header.kind is Kind.DATA) == key.startswith("tx/"), (key, header)
            else:
                assert header.sender not in (ENVIRONMENT, 0xFFFF), (key, header)


def _final(role: str, ident: str, kinds: dict[RejectKind, int], final: bool = True) -> bytes:
    ledger = RejectLedger()
    for kind, n in kinds.items():
        for _ in range(n):
            ledger.add("x", kind)
    return rejection_report(role, ident, 4321, ledger, final=final)


def test_the_recorder_takes_a_final_report_only_from_the_role_its_key_names() -> None:
    report = _final("agent", "2", {RejectKind.REPLAY: 3, RejectKind.BAD_TAG: 1})
    role, ident, body = check_final_report("ctl/rejected/agent/2", report)
    assert (role, ident, body["total"], body["final"]) == ("agent", "2", 4, True)
    # Another role's report on this key, a report that is not the final one, a key that
    # is not a report's, and no report at all: each refused with its kind.
    with pytest.raises(ProtocolError) as e:
        check_final_report("ctl/rejected/agent/3", report)
    assert e.value.kind is RejectKind.SPOOFED_SENDER
    with pytest.raises(ProtocolError) as e:
        check_final_report("ctl/rejected/agent/2", _final("agent", "2", {}, final=False))
    assert e.value.kind is RejectKind.BAD_BODY
    with pytest.raises(ProtocolError):
        check_final_report("ctl/rejected/**", report)
    with pytest.raises(WireError):
        check_final_report("ctl/rejected/agent/2", b"AC\x01garbage")


def test_an_acknowledgement_must_name_the_role_and_its_total() -> None:
    ack = final_ack("coordinator", "coordinator", 7)
    assert ack_problem(ack, "coordinator", "coordinator", 7) is None
    assert "total 7, not coordinator coordinator 8" in ack_problem(ack, "coordinator",
                                                                   "coordinator", 8)
    assert "agent" in ack_problem(ack, "agent", "0", 7)
    # A report echoed back is not an acknowledgement, nor are bytes that do not decode.
    assert "not the recorder's" in ack_problem(_final("coordinator", "coordinator", {}),
                                               "coordinator", "coordinator", 0)
    assert "malformed" in ack_problem(b"\x00" * 8, "coordinator", "coordinator", 7)


def test_a_roles_final_counts_stand_over_a_later_copy_of_an_earlier_report() -> None:
    from agentcomm.record.rejections import last_counts

    def body(message: bytes) -> dict:
        return decode_control(message)[1]

    early = body(_final("agent", "0", {RejectKind.REPLAY: 2}, final=False))
    final = body(_final("agent", "0", {RejectKind.REPLAY: 2}))
    later = body(_final("agent", "1", {RejectKind.REPLAY: 5}, final=False))
    got = last_counts([early, final, early, {"role": "agent", "id": "0", "total": "x"},
                       later, {"no": "report"}])
    assert got["agent 0"]["final"] and got["agent 0"]["total"] == 2
    assert got["agent 1"] == {"total": 5, "final": False, "counts": {"replay": 5},
                              "last": {"replay": "x"}}
    assert set(got) == {"agent 0", "agent 1"}
    # A higher count is newer, final or not (a role's counts only grow).
    more = body(_final("agent", "0", {RejectKind.REPLAY: 3}, final=False))
    assert last_counts([final, more])["agent 0"]["total"] == 3
