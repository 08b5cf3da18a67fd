"""The fuzzer of the hostile-input tests: random bytes, bad magic, wrong version, truncated
headers, lengths that disagree, oversized and deeply nested msgpack, unknown kinds and
encodings, well-formed messages with a wrong episode id, a spoofed sender or a step that is not
the current one, and exact replays of earlier messages of the run.

Pure (no Zenoh): the fuzz test publishes what :class:`Fuzzer` makes.  Test-only code, so it
lives under tests/support rather than in the library.
"""

from __future__ import annotations

import random
import struct
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field

import msgpack

from agentcomm.wire import (
    COORDINATOR,
    ENVIRONMENT,
    HEADER_SIZE,
    MAGIC,
    MAX_BODY,
    MAX_DEPTH,
    PLAIN_VERSION,
    Encoding,
    Kind,
    encode_control,
    encode_data,
)

_HEADER = struct.Struct("!2sBBHHHHBBII")
PROXY = 0xFFFF


def raw_header(kind: int = int(Kind.CONTROL), sender: int = ENVIRONMENT, receiver: int = 0,
               stamp: int = 0, seq: int = 0, copy: int = 0, encoding: int = 0,
               episode: int = 0, body_len: int = 0, magic: bytes = MAGIC,
               version: int = PLAIN_VERSION) -> bytes:
    """A header with any field values, valid or not (for hostile messages)."""
    return _HEADER.pack(magic, version, kind, sender, receiver, stamp, seq, copy, encoding,
                        episode, body_len)


def family(key: str) -> str:
    """The family of a run's key, ``tx`` for ``tx/0`` as for ``agentcomm/RUN/tx/0``: the
    segment before the node.  (Matching ``"/tx/" in key`` missed the short keys the deploy
    test uses, so its "spoofed" tx messages were control messages from a sender drawn among
    0, 1 and the coordinator, which on ``tx/0``, ``tx/1`` and ``tx/coordinator`` is the key's
    own node: a well-formed END_OF_STEP that an unauthenticated run must take as genuine.)"""
    parts = key.split("/")
    return parts[-2] if len(parts) >= 2 else ""


def nested(depth: int) -> bytes:
    """msgpack of a map nested ``depth`` deep (without recursion in Python)."""
    return b"\x81\xa1k" * (depth - 1) + b"\x80"


@dataclass
class Fuzzer:
    """Hostile messages for the keys of a run.  ``node_of(key)`` gives the node a key belongs
    to (its last chunk); ``replays`` holds earlier genuine messages to send again."""

    seed: int = 0
    episodes_in_flight: Callable[[], Iterable[int]] = lambda: (0,)
    replays: dict[str, list[bytes]] = field(default_factory=dict)
    max_replays: int = 200

    def __post_init__(self) -> None:
        self.rng = random.Random(self.seed)
        self.made: dict[str, int] = {}

    def remember(self, key: str, payload: bytes) -> None:
        """Keep a genuine message of the run for replay later (bounded)."""
        kept = self.replays.setdefault(key, [])
        if len(kept) < self.max_replays:
            kept.append(bytes(payload))
        else:
            kept[self.rng.randrange(self.max_replays)] = bytes(payload)

    # Every generator returns (kind, payload) for a message on ``key`` to ``node``.
    def _random(self, key, node):
        return "random", self.rng.randbytes(self.rng.randrange(0, 200))

    def _bad_magic(self, key, node):
        body = msgpack.packb({"t": 0})
        return "bad_magic", raw_header(magic=b"ZZ", body_len=len(body)) + body

    def _bad_version(self, key, node):
        body = msgpack.packb({"t": 0})
        return "bad_version", raw_header(version=PLAIN_VERSION + 7, body_len=len(body)) + body

    def _truncated(self, key, node):
        return "truncated", raw_header()[: self.rng.randrange(0, HEADER_SIZE)]

    def _length(self, key, node):
        body = msgpack.packb({"t": 0, "x": list(range(10))})
        claimed = len(body) + self.rng.choice([-5, -1, 1, 9, 1000])
        return "length", raw_header(body_len=max(0, claimed)) + body

    def _oversized(self, key, node):
        # A header announcing more than MAX_BODY (and a little data): never allocate.
        return "oversized", raw_header(body_len=MAX_BODY + 1 + self.rng.randrange(1 << 20)) \
            + b"\0" * 64

    def _huge_array(self, key, node):
        # msgpack claiming an array of 4 billion elements in a few bytes.
        body = b"\xdd\xff\xff\xff\xff"
        return "oversized", raw_header(body_len=len(body)) + body

    def _nested(self, key, node):
        body = nested(MAX_DEPTH + 1 + self.rng.randrange(2000))
        return "nested", raw_header(body_len=len(body)) + body

    def _msgpack(self, key, node):
        body = self.rng.choice([b"\xc1", b"\xd9\xff", b"\x92\x01", b"\x81\x01\x02",
                                b"\xc7\x05\x01ab"])
        return "msgpack", raw_header(body_len=len(body)) + body

    def _bad_kind(self, key, node):
        body = msgpack.packb({"t": 0})
        return "bad_kind", raw_header(kind=200, body_len=len(body)) + body

    def _wrong_episode(self, key, node):
        ep = 4_000_000_000 - self.rng.randrange(1000)
        if family(key) in ("rx", "tx"):
            return "wrong_episode", encode_data(sender=0, receiver=1, stamp=0, seq=0, copy=0,
                                                episode=ep, values=[0.5] * 4,
                                                encoding=Encoding.F32)
        return "wrong_episode", encode_control(Kind.CONTROL, sender=ENVIRONMENT, receiver=0,
                                               stamp=0, episode=ep, body={"t": 0})

    def _spoofed(self, key, node):
        """A well-formed message whose sender cannot have sent it on this key: a copy on
        ``tx/K`` or an action on ``act/K`` from a node other than K, a delivery on ``rx/K``
        from a node that has no link to K (K itself, or an id no task uses), and control or
        observations from a node other than their only source (environment, proxy)."""
        ep = self.rng.choice(list(self.episodes_in_flight()) or [0])
        fam = family(key)
        if fam in ("tx", "act"):
            liar = self.rng.choice([n for n in (0, 1, 2, 3, COORDINATOR) if n != node])
        elif fam == "rx":
            liar = self.rng.choice([node, 200, 249])
        else:
            liar = self.rng.choice([0, 1, COORDINATOR])
        if fam in ("tx", "rx"):
            return "spoofed_sender", encode_data(sender=liar, receiver=node if node < 250
                                                 else 0, stamp=0, seq=0, copy=0, episode=ep,
                                                 values=[1.0] * 8, encoding=Encoding.F32)
        if fam == "act":
            return "spoofed_sender", encode_control(Kind.CONTROL, sender=liar, receiver=0,
                                                    stamp=0, episode=ep, body={"t": 0})
        kind = Kind.END_OF_STEP if self.rng.random() < 0.5 else Kind.CONTROL
        return "spoofed_sender", encode_control(kind, sender=liar, receiver=0, stamp=0,
                                                episode=ep, body={"t": 0, "n": 0})

    def _replay(self, key, node):
        old = self.replays.get(key)
        if not old:
            return self._random(key, node)
        return "replay", self.rng.choice(old)

    def _bad_frame(self, key, node):
        """A malformed frame (agentcomm/protocol/framing.py): wrong count, stray bytes, a length
        prefix past the end, a huge count."""
        head = struct.Struct("!2sBBI")
        one = raw_header()
        choice = self.rng.randrange(4)
        if choice == 0:
            body = head.pack(b"AF", 1, 0, 3) + struct.pack("!I", len(one)) + one
        elif choice == 1:
            body = head.pack(b"AF", 1, 0, 1) + struct.pack("!I", len(one)) + one + b"xx"
        elif choice == 2:
            body = head.pack(b"AF", 1, 0, 1) + struct.pack("!I", 1 << 30) + one
        else:
            body = head.pack(b"AF", 1, 0, 0xFFFFFFFF)
        return "frame", body

    def _framed(self, key, node):
        """A well-formed frame of hostile messages (each must be rejected on its own)."""
        inner = [getattr(self, g)(key, node)[1] for g in
                 self.rng.sample(["_random", "_bad_magic", "_truncated", "_length",
                                  "_msgpack", "_spoofed", "_wrong_episode"], 3)]
        parts = [struct.pack("!2sBBI", b"AF", 1, 0, len(inner))]
        for m in inner:
            parts += [struct.pack("!I", len(m)), m]
        return "framed", b"".join(parts)

    GENERATORS = ("_random", "_bad_magic", "_bad_version", "_truncated", "_length",
                  "_oversized", "_huge_array", "_nested", "_msgpack", "_bad_kind",
                  "_wrong_episode", "_spoofed", "_replay", "_bad_frame", "_framed")

    def message(self, key: str, node: int, which: str | None = None) -> tuple[str, bytes]:
        name = which or self.rng.choice(self.GENERATORS)
        kind, payload = getattr(self, name)(key, node)
        self.made[kind] = self.made.get(kind, 0) + 1
        return kind, payload


