"""Tests of agentcomm.protocol.auth: tags, routes (who may say what), key files, vectors."""

from __future__ import annotations

import json
import re
from pathlib import Path

import pytest

from agentcomm.protocol.auth import (
    AuthError,
    RoleKeys,
    derive_role_keys,
    pair_key,
    role_label,
    roster,
    route,
    spec_digest,
    strip,
)
from agentcomm.wire import (
    ENVIRONMENT,
    Encoding,
    Kind,
    WireError,
    decode_control,
    decode_data,
    encode_control,
    encode_data,
)

MASTER = bytes(range(32))
PEERS = roster(4)
VECTOR_Q4_HEX = "414301010003ffff0001ffff0002ffffffff0000000b82a16e05a170c4030f83f0"
# docs/wire.md, "Vector 3": vector 2 sealed by agent 3 on agentcomm/r1/tx/3 for the proxy.
VECTOR_SEALED_HEX = ("414302010003ffff0001ffff0002ffffffff0000000b82a16e05a170c4030f83f0"
                     "01ffff143322f9502db7878b960d05a0463e57")
PAIR_HEX = "4c322062752193d796edd83726cd367ed926d8287b7ccdbe8b7113f03d80616b"


def keys(label: str) -> RoleKeys:
    return derive_role_keys(MASTER, label, PEERS)


def stop() -> bytes:
    return encode_control(Kind.CONTROL, sender=ENVIRONMENT, receiver=0xFFFF, stamp=0,
                          episode=0, body={})


def test_vector_of_the_document() -> None:
    assert pair_key(MASTER, "agent-3", "proxy").hex() == PAIR_HEX
    assert pair_key(MASTER, "proxy", "agent-3").hex() == PAIR_HEX  # symmetric
    sealed = keys("agent-3").seal("agentcomm/r1/tx/3", "tx/3", bytes.fromhex(VECTOR_Q4_HEX))
    assert sealed.hex() == VECTOR_SEALED_HEX
    assert keys("proxy").open("agentcomm/r1/tx/3", "tx/3", sealed) == "agent-3"
    doc = (Path(__file__).resolve().parents[1] / "docs" / "wire.md").read_text()
    flat = "".join(doc.split())
    assert VECTOR_SEALED_HEX in flat and PAIR_HEX in flat


def test_sealed_messages_decode_as_before() -> None:
    msg = encode_data(sender=1, receiver=2, stamp=3, seq=4, copy=0, episode=5,
                      values=[0.25, 0.5], encoding=Encoding.F32)
    sealed = keys("proxy").seal("agentcomm/r/rx/2", "rx/2", msg)
    a, b = decode_data(msg), decode_data(sealed)
    assert a.header == b.header and a.values.tolist() == b.values.tolist()
    assert strip(sealed) == msg
    s = keys("env").seal("agentcomm/r/ctl/stop", "ctl/stop", stop())
    assert decode_control(s) == decode_control(stop())
    # A broadcast of the environment carries one tag per peer.
    assert len(s) == len(stop()) + 1 + 18 * (len(PEERS) - 1)


@pytest.mark.parametrize("label", [p for p in PEERS if p != "env"])
def test_every_peer_accepts_the_environments_broadcast(label: str) -> None:
    s = keys("env").seal("agentcomm/r/ctl/start", "ctl/start", stop())
    assert keys(label).open("agentcomm/r/ctl/start", "ctl/start", s) == "env"


def test_routes_bind_the_sender() -> None:
    assert route("tx/3").signer == "agent-3" and route("tx/3").recipients == ("proxy",)
    assert route("tx/coordinator").signer == "coordinator"
    assert route("rx/1").signer == "proxy" and route("rx/1").recipients == ("agent-1",)
    assert route("obs/coordinator").recipients == ("coordinator",)
    assert route("act/0").signer == "agent-0" and route("act/0").recipients == ("env",)
    assert route("ctl/load").signer == "proxy"
    assert route("ctl/start").signer == "env" and route("ctl/start").recipients is None
    assert route("ctl/rejected/agent/2").signer == "agent-2"
    assert "proxy" in route("ctl/rejected/agent/2").recipients
    assert route("ctl/config/proxy/proxy").recipients == ("env", "up")
    assert route("ctl/rejected/agent/2/ack").signer == "proxy"
    assert route("ctl/rejected/agent/2/ack").recipients == ("agent-2",)
    # A key naming no role is one nobody may sign on (an AuthError, refused as a bad tag),
    # never a ValueError out of a role's check.
    for bad in ("tx/environment", "alive/agent/0/1/x", "ctl/rejected/x", "foo",
                "ctl/rejected/foo/bar", "ctl/rejected/*/0", "ctl/rejected/agent/x",
                "ctl/config/nobody/1", "ctl/rejected/x/y/ack", "ctl/rejected/agent/0/nak"):
        with pytest.raises(AuthError):
            route(bad)


def test_a_role_cannot_sign_for_another() -> None:
    agent = keys("agent-0")
    for key in ("ctl/start", "ctl/stop", "rx/1", "tx/1", "obs/1", "act/1", "ctl/load"):
        with pytest.raises(AuthError, match="may not publish"):
            agent.seal(f"agentcomm/r/{key}", key, stop())


def test_a_compromised_agent_cannot_forge_the_environment() -> None:
    """Agent 0 holds only its own pair keys: whatever it tags with them, nobody else takes
    as the environment's (nor the proxy's, nor another agent's)."""
    agent = keys("agent-0")
    msg = bytearray(stop())
    msg[2] = 2
    for peer, k in agent.pairs.items():
        import hashlib
        import hmac

        from agentcomm.protocol.auth import node_of
        tag = hmac.digest(k, b"agentcomm/r/ctl/stop\0" + bytes(msg), hashlib.sha256)[:16]
        forged = bytes(msg) + bytes((1,)) + node_of(peer).to_bytes(2, "big") + tag
        for victim in PEERS:
            if victim in ("env", "agent-0"):
                continue
            with pytest.raises(AuthError):
                keys(victim).open("agentcomm/r/ctl/stop", "ctl/stop", forged)


def test_missing_wrong_and_moved_tags_are_rejected() -> None:
    proxy = keys("proxy")
    msg = encode_data(sender=3, receiver=0, stamp=0, seq=0, copy=0, episode=0,
                      values=[1.0], encoding=Encoding.F32)
    with pytest.raises(AuthError, match="unauthenticated"):
        proxy.open("agentcomm/r/tx/3", "tx/3", msg)
    sealed = keys("agent-3").seal("agentcomm/r/tx/3", "tx/3", msg)
    flipped = bytearray(sealed)
    flipped[30] ^= 1  # one payload bit
    with pytest.raises(AuthError, match="bad tag"):
        proxy.open("agentcomm/r/tx/3", "tx/3", bytes(flipped))
    with pytest.raises(AuthError, match="bad tag"):  # the same bytes on another agent's key
        proxy.open("agentcomm/r/tx/2", "tx/2", sealed)
    with pytest.raises(AuthError, match="bad tag"):  # another run
        proxy.open("agentcomm/other/tx/3", "tx/3", sealed)
    with pytest.raises(WireError):  # a truncated trailer
        proxy.open("agentcomm/r/tx/3", "tx/3", sealed[:-1])
    with pytest.raises(AuthError, match="no tag for agent-1"):  # not meant for agent 1
        keys("agent-1").open("agentcomm/r/tx/3", "tx/3", sealed)
    # Another run's master gives other keys.
    other = derive_role_keys(b"\1" * 32, "agent-3", PEERS)
    with pytest.raises(AuthError, match="bad tag"):
        proxy.open("agentcomm/r/tx/3", "tx/3", other.seal("agentcomm/r/tx/3", "tx/3", msg))


def test_key_files(tmp_path) -> None:
    k = keys("agent-2")
    again = RoleKeys.from_json(k.to_json(), want="agent-2")
    assert again.pairs == k.pairs and "env" in again.pairs and "agent-2" not in again.pairs
    with pytest.raises(ValueError, match="agent-2's, not agent-1's"):
        RoleKeys.from_json(k.to_json(), want="agent-1")
    master = json.dumps({"format": "agentcomm-run-key/2", "master": MASTER.hex(), "agents": 4})
    assert RoleKeys.from_json(master, want="agent-2").pairs == k.pairs
    with pytest.raises(ValueError, match="no key for agent-7"):
        RoleKeys.from_json(master, want="agent-7")
    for bad in ("{", "[]", '{"format": "x"}', '{"format": "agentcomm-run-key/2"}'):
        with pytest.raises(ValueError, match="run key file"):
            RoleKeys.from_json(bad, want="env")
    assert role_label("agent", "3") == "agent-3" and role_label("env", "env") == "env"


def test_spec_digest_is_stable_and_sensitive() -> None:
    body = {"episode": 1, "seed": 42, "settings": {"loss": 0.3}}
    assert spec_digest(body) == spec_digest(dict(reversed(list(body.items()))))
    assert spec_digest(body) != spec_digest({**body, "seed": 43})
    assert re.fullmatch(r"[0-9a-f]{16}", spec_digest(body))


def test_pair_mac_is_hmac_sha256() -> None:
    """The proxy's HMAC with precomputed key states (auth.PairMac, issue 11) gives the tags
    of hmac.digest for keys shorter, equal to and longer than SHA-256's block, any split of
    the message into parts, and the empty message."""
    import hmac as std_hmac
    import os

    from agentcomm.protocol.auth import PairMac

    for klen in (0, 1, 32, 63, 64, 65, 200):
        key = os.urandom(klen)
        mac = PairMac(key)
        for n in (0, 1, 55, 56, 64, 1650, 10_000):
            data = os.urandom(n)
            want = std_hmac.digest(key, data, "sha256")
            assert mac.digest(data) == want
            assert mac.digest(data[:n // 3], memoryview(data)[n // 3:]) == want
    assert mac.digest(b"a") != PairMac(os.urandom(32)).digest(b"a")
