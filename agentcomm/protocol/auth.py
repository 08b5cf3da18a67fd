"""Authenticated messages: who may say what on which key, and the tags that prove it.

Every message of an authenticated run (wire version 2, docs/wire.md) ends with a *tag
trailer*: one HMAC-SHA256 tag, truncated to 16 bytes, per intended recipient.  Each tag is
computed with the **pair key** of (sender role, recipient role) over the full key expression
and the header and body::

    tag = HMAC-SHA256(K(sender, recipient), key_expr || 0x00 || header(v2) || body)[:16]

Pair keys are derived from the run's secret (the *master*, which only ``up`` or the operator
holds): ``K(a, b) = HMAC-SHA256(master, "agentcomm pair key v2" || 0 || min(a,b) || 0 ||
max(a,b))``.  A role is given only the pair keys it is an end of (its *role key file*), so a
compromised agent can sign only as itself: it holds no key shared between the environment and
anyone else, and cannot forge a start, a stop, an observation for another agent or a delivery.
The key expression binds the sender's *role* as well: :func:`route` says, for every key, which
role must have signed it and for whom (``tx/X`` only X, ``rx/*`` only the proxy, ``obs/*`` and
``ctl/*`` only the environment, ``ctl/decisions/X`` only X for the proxy, ...).  A tag is
therefore checked with the key of the role that may publish there, never with one the
message names itself.

Everything here is pure (no I/O): :class:`RoleKeys` is what a role process holds,
:func:`derive_role_keys` what ``up`` and ``security init`` hand out.
"""

from __future__ import annotations

import hashlib
import hmac
import json
import secrets
import struct
from collections.abc import Iterable
from dataclasses import dataclass, field
from functools import lru_cache

from agentcomm.wire import (
    AUTH_VERSION,
    COORDINATOR,
    ENVIRONMENT,
    HEADER_SIZE,
    PLAIN_VERSION,
    SUPERVISOR,
    TAG_ENTRY,
    TAG_SIZE,
    Header,
    RejectKind,
    WireError,
    split_trailer,
)

PROXY_NODE = 0xFFFF  # the proxy's node id (agentcomm.protocol.lockstep.PROXY)
#: ``agentcomm ctl``: an operator who changes the proxy's channel live (issue 13).  It shares a
#: pair key with the proxy only, and signs only its queries on ``ctl/channel``.
OPERATOR = "operator"
OPERATOR_NODE = 0xFFFB
KEY_BYTES = 32
FILE_FORMAT = "agentcomm-run-key/2"
_PAIR_LABEL = b"agentcomm pair key v2"
_U16 = struct.Struct("!H")


class AuthError(WireError):
    """A message whose tag is missing, wrong, or from a role that may not publish there
    (rejection kind ``bad_tag`` unless told otherwise)."""

    def __init__(self, message: str, kind: RejectKind = RejectKind.BAD_TAG) -> None:
        super().__init__(message, kind)


# ---------------------------------------------------------------------------------------------
# Roles and node ids


_AUTH_BYTE = bytes((AUTH_VERSION,))
_IPAD = bytes(x ^ 0x36 for x in range(256))  # translate tables: every byte XOR the pad
_OPAD = bytes(x ^ 0x5C for x in range(256))


class PairMac:
    """HMAC-SHA256 under one pair key (RFC 2104) with the padded key's two hash states
    computed once: the tags of ``hmac.digest(key, data, "sha256")`` (tested), without the
    key schedule OpenSSL's one-shot HMAC redoes per call, about half of a small message's
    cost (issue 11: the proxy seals or opens a few messages per copy)."""

    __slots__ = ("_inner", "_outer")

    def __init__(self, key: bytes) -> None:
        if len(key) > 64:  # SHA-256's block size; a longer key is hashed first
            key = hashlib.sha256(key).digest()
        key = key.ljust(64, b"\0")
        self._inner = hashlib.sha256(key.translate(_IPAD))
        self._outer = hashlib.sha256(key.translate(_OPAD))

    def digest(self, *parts: bytes) -> bytes:
        """The HMAC of the concatenation of ``parts``."""
        h = self._inner.copy()
        for p in parts:
            h.update(p)
        o = self._outer.copy()
        o.update(h.digest())
        return o.digest()


def role_label(role: str, ident: str) -> str:
    """The name a role has in key files and pair keys: ``env``, ``proxy``, ``coordinator``,
    ``up`` or ``agent-<i>``."""
    if role == "agent":
        return f"agent-{int(ident)}"
    if role in ("env", "proxy", "coordinator", "up", OPERATOR):
        return role
    raise ValueError(f"unknown role {role!r}")


_NODE_OF = {"env": ENVIRONMENT, "proxy": PROXY_NODE, "coordinator": COORDINATOR,
            "up": SUPERVISOR, OPERATOR: OPERATOR_NODE}
_LABEL_OF = {v: k for k, v in _NODE_OF.items()}


def node_of(label: str) -> int:
    """The wire node id of role ``label``."""
    if label.startswith("agent-"):
        return int(label[6:])
    return _NODE_OF[label]


@lru_cache(maxsize=1024)  # every tag made or checked names its recipient this way
def _tag_id(label: str) -> bytes:
    """The 2-byte recipient id of role ``label`` in a tag entry."""
    return _U16.pack(node_of(label))


def label_of(node: int) -> str:
    return _LABEL_OF.get(node) or f"agent-{int(node)}"


def roster(n_agents: int, coordinator: bool = True) -> list[str]:
    """Every role label of a run with ``n_agents`` agents (the supervisor ``up`` included)."""
    return (["env", "proxy"] + (["coordinator"] if coordinator else []) + ["up"]
            + [f"agent-{i}" for i in range(n_agents)])


def _name_label(name: str) -> str:
    """The role label of a node name in a key (``3`` -> agent-3, ``coordinator``)."""
    if name == "coordinator":
        return "coordinator"
    if name.isdigit():
        return f"agent-{int(name)}"
    raise AuthError(f"no role publishes on node {name!r}")


def _key_label(role: str, ident: str, suffix: str) -> str:
    """:func:`role_label` of a role named in a key: a name no role has is a key nobody may
    publish on (an AuthError, refused like a bad tag), never a ValueError out of a check."""
    try:
        return role_label(role, ident)
    except ValueError:
        raise AuthError(f"no role {role!r} {ident!r} publishes on {suffix!r}") from None


@dataclass(frozen=True)
class Route:
    """Who must have signed a message on a key, and for whom it is tagged (None: everyone
    the signer shares a key with, i.e. a broadcast of the environment)."""

    signer: str
    recipients: tuple[str, ...] | None


@lru_cache(maxsize=4096)  # a pure function of the key; every message asks (seal and open)
def route(suffix: str) -> Route:
    """The route of a key expression below ``agentcomm/<run>/`` (``tx/3``, ``ctl/start``)."""
    parts = suffix.split("/")
    head = parts[0]
    if head == "tx" and len(parts) == 2:
        return Route(_name_label(parts[1]), ("proxy",))
    if head == "rx" and len(parts) == 2:
        return Route("proxy", (_name_label(parts[1]),))
    if head == "obs" and len(parts) == 2:
        return Route("env", (_name_label(parts[1]),))
    if head == "act" and len(parts) == 2:
        return Route(_name_label(parts[1]), ("env",))
    if head == "ctl" and len(parts) >= 2:
        what = parts[1]
        if what == "channel" and len(parts) == 2:  # live control: the operator asks the proxy
            return Route(OPERATOR, ("proxy",))
        if what == "channel" and parts[2:] == ["reply"]:  # (the suffix its replies are tagged as)
            return Route("proxy", (OPERATOR,))
        if what == "load" and len(parts) == 2:
            return Route("proxy", ("env",))
        if what == "decisions" and len(parts) == 3:  # a node's decisions, for the recorder
            return Route(_name_label(parts[2]), ("proxy",))
        if what == "rejected" and len(parts) == 5 and parts[4] == "ack":
            # The recorder's acknowledgement of a role's final counts (a reply's suffix).
            return Route("proxy", (_key_label(parts[2], parts[3], suffix),))
        if what in ("rejected", "config") and len(parts) == 4:
            label = _key_label(parts[2], parts[3], suffix)
            # Rejection counts go to the recorder (the proxy) and to whoever supervises.
            return Route(label, ("proxy", "env", "up") if what == "rejected"
                         else ("env", "up"))
        if len(parts) == 2:
            return Route("env", None)
    raise AuthError(f"no role may publish on {suffix!r}")


# ---------------------------------------------------------------------------------------------
# Keys


def new_master() -> bytes:
    """A fresh run secret (32 random bytes)."""
    return secrets.token_bytes(KEY_BYTES)


def pair_key(master: bytes, a: str, b: str) -> bytes:
    lo, hi = sorted((a, b))
    return hmac.digest(master, _PAIR_LABEL + b"\0" + lo.encode() + b"\0" + hi.encode(),
                       "sha256")


def derive_role_keys(master: bytes, label: str, peers: Iterable[str]) -> RoleKeys:
    """The key file of role ``label``: its pair keys with every peer (never the master).  The
    operator (``agentcomm ctl``) and the proxy share a key; no other role has one with it, so
    the environment's broadcasts carry no tag for it."""
    return RoleKeys(label, {p: pair_key(master, label, p) for p in peers_of(label, peers)})


def peers_of(label: str, peers: Iterable[str]) -> list[str]:
    """The roles ``label`` shares a pair key with, of a run's ``peers``."""
    if label == OPERATOR:
        return ["proxy"]
    out = [p for p in peers if p not in (label, OPERATOR)]
    return [*out, OPERATOR] if label == "proxy" else out


def spec_digest(body: dict) -> str:
    """16 hex digits identifying an episode spec (its ``ctl/start`` body): roles acknowledge
    it so the environment can check every result came from the spec it sent."""
    text = json.dumps(body, sort_keys=True, separators=(",", ":"), default=str)
    return hashlib.sha256(text.encode()).hexdigest()[:16]


@dataclass
class RoleKeys:
    """What one role holds: its label and its pair keys, and the signing and checking of
    messages with them.  ``counts`` tallies the tags checked and made (for the report)."""

    label: str
    pairs: dict[str, bytes]
    counts: dict[str, int] = field(default_factory=lambda: {"signed": 0, "verified": 0})
    _topics: dict[str, bytes] = field(default_factory=dict, repr=False)
    #: (key, suffix) -> what sealing on it takes: the topic bytes and (tag id, pair key) per
    #: recipient; (key, suffix) -> what opening takes: (signer, pair key, topic bytes).  Both
    #: are pure functions of the key and the pairs, asked for every message (issue 11).
    _seals: dict[tuple[str, str], tuple[bytes, bytes, tuple]] = field(
        default_factory=dict, repr=False, compare=False)
    _opens: dict[tuple[str, str], tuple[str, PairMac | None, bytes]] = field(
        default_factory=dict, repr=False, compare=False)

    @property
    def node(self) -> int:
        return node_of(self.label)

    def peers(self) -> list[str]:
        return sorted(self.pairs)

    # -- files ------------------------------------------------------------------------------
    def to_json(self) -> str:
        return json.dumps({"format": FILE_FORMAT, "role": self.label,
                           "pairs": {p: k.hex() for p, k in sorted(self.pairs.items())}},
                          indent=1)

    @staticmethod
    def from_json(text: str, *, want: str | None = None) -> RoleKeys:
        """A role key file, or a master key file (from which the keys of ``want`` and its
        peers are derived).  Raises ValueError with what is wrong."""
        try:
            doc = json.loads(text)
        except ValueError:
            raise ValueError("not a run key file (JSON expected)") from None
        if not isinstance(doc, dict) or doc.get("format") != FILE_FORMAT:
            raise ValueError(f"not a run key file (format {FILE_FORMAT!r} expected)")
        try:
            if "master" in doc:
                if want is None:
                    raise ValueError("a master key file needs the role it is used for")
                master = bytes.fromhex(doc["master"])
                peers = [*roster(int(doc["agents"])), OPERATOR]
                if want not in peers:
                    raise ValueError(f"the master key file is for {doc['agents']} agents; "
                                     f"it has no key for {want}")
                return derive_role_keys(master, want, peers)
            keys = RoleKeys(str(doc["role"]),
                            {str(p): bytes.fromhex(k) for p, k in doc["pairs"].items()})
        except (KeyError, TypeError, ValueError) as exc:
            if isinstance(exc, ValueError) and "master" in str(exc):
                raise
            raise ValueError(f"malformed run key file ({type(exc).__name__}: {exc})") \
                from None
        if want is not None and keys.label != want:
            raise ValueError(f"this run key file is {keys.label}'s, not {want}'s: give each "
                             "role its own file")
        if any(len(k) != KEY_BYTES for k in keys.pairs.values()):
            raise ValueError("malformed run key file (keys must be 32 bytes)")
        return keys

    # -- tags -------------------------------------------------------------------------------
    def _topic(self, key: str) -> bytes:
        t = self._topics.get(key)
        if t is None:
            if len(self._topics) > 4096:
                self._topics.clear()
            t = self._topics[key] = key.encode() + b"\0"
        return t

    def _sealing(self, key: str, suffix: str) -> tuple[bytes, bytes, tuple]:
        """(topic bytes, trailer count byte, ((tag id, pair key), ...)) of sealing on
        ``key``; raises AuthError when this role may not publish there."""
        got = self._seals.get((key, suffix))
        if got is not None:
            return got
        r = route(suffix)
        if r.signer != self.label:
            raise AuthError(f"{self.label} may not publish on {suffix} (only {r.signer})")
        recipients = self.peers() if r.recipients is None else r.recipients
        # a recipient this role shares no key with (e.g. no coordinator) gets no tag
        tags = tuple((_tag_id(p), PairMac(self.pairs[p])) for p in recipients
                     if p in self.pairs)
        if not tags or len(tags) > 255:
            raise AuthError(f"{self.label} shares no key with any recipient of {suffix}")
        if len(self._seals) > 4096:
            self._seals.clear()
        got = self._seals[(key, suffix)] = (self._topic(key), bytes((len(tags),)), tags)
        return got

    def seal(self, key: str, suffix: str, message: bytes) -> bytes:
        """``message`` (version 1, as encoded) as version 2 with its tag trailer, for the
        recipients of ``key`` (``suffix`` is the key below ``agentcomm/<run>/``)."""
        topic, count, tags = self._sealing(key, suffix)
        if message[2] != PLAIN_VERSION:
            raise AuthError(f"seal: message of wire version {message[2]}, expected "
                            f"{PLAIN_VERSION}")
        signed = b"".join((message[:2], _AUTH_BYTE, message[3:]))
        out = [signed, count]
        for tag_id, mac in tags:
            out.append(tag_id)
            out.append(mac.digest(topic, signed)[:TAG_SIZE])
        self.counts["signed"] += 1
        return b"".join(out)

    def _opening(self, key: str, suffix: str) -> tuple[str, PairMac | None, bytes]:
        got = self._opens.get((key, suffix))
        if got is None:
            r = route(suffix)
            if len(self._opens) > 4096:
                self._opens.clear()
            k = self.pairs.get(r.signer)
            got = self._opens[(key, suffix)] = (r.signer, None if k is None else PairMac(k),
                                                self._topic(key))
        return got

    def open(self, key: str, suffix: str, message: bytes) -> str:
        """Check ``message`` received on ``key``; returns the signer's label, raises AuthError
        (a missing, wrong or misplaced tag) or WireError (a malformed message)."""
        signer, mac, topic = self._opening(key, suffix)
        version = message[2] if len(message) > 2 else None
        if version == PLAIN_VERSION:
            Header.unpack(message)  # a malformed header is named as such (hostile.classify)
            raise AuthError("unauthenticated message (wire version 1, no tag) in an "
                            "authenticated run")
        if mac is None:
            raise AuthError(f"bad tag: {self.label} takes nothing from {signer} on {suffix}")
        signed_len, tags = split_trailer(message)
        me = _tag_id(self.label)
        for i in range(0, len(tags), TAG_ENTRY):
            if tags[i:i + 2] == me:
                want = mac.digest(topic, memoryview(message)[:signed_len])
                if hmac.compare_digest(want[:TAG_SIZE], tags[i + 2:i + TAG_ENTRY]):
                    self.counts["verified"] += 1
                    return signer
                raise AuthError(f"bad tag: not signed by {signer} (forged or altered "
                                f"message on {suffix})")
        raise AuthError(f"bad tag: no tag for {self.label} on {suffix} (forged, or not meant "
                        "for this role)")


def strip(message: bytes) -> bytes:
    """``message`` without its trailer, as version 1 (what an in-process test compares)."""
    if len(message) > 2 and message[2] == AUTH_VERSION:
        signed_len, _ = split_trailer(message)
        return message[:2] + bytes((PLAIN_VERSION,)) + message[3:signed_len]
    return message


__all__ = ["OPERATOR", "AuthError", "HEADER_SIZE", "RoleKeys", "Route", "derive_role_keys",
           "label_of", "new_master", "node_of", "pair_key", "peers_of", "role_label", "roster",
           "route", "spec_digest", "strip"]
