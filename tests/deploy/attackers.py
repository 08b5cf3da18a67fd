"""The attacks of issue 10, as a hostile Zenoh session would make them while a run goes on.

:class:`Attacker` joins a run's Zenoh network (with whatever credentials the test gives it:
none, or a stolen role's) and, until closed, keeps making every attack listed in the issue:

* ``start``: forged ``ctl/start`` for future (and current) episode ids, the run's spec with
  another seed and loss 1.0;
* ``rx``: forged deliveries raced ahead of the proxy's, with the next sequence number, and a
  forged END_OF_STEP;
* ``stop``/``error``: a forged ``ctl/stop`` and a ``ctl/error`` full of terminal escapes;
* ``tx``: copies on another sender's ``tx`` key;
* ``alive``: a liveliness token ``alive/agent/0/<fake pid>/<fake token>`` declared and
  withdrawn, and a copy of a genuine token's key declared and withdrawn;
* ``replay``: genuine messages of the run republished verbatim (their tags are valid).

Each forged message goes out twice: unauthenticated (wire version 1) and sealed with keys the
attacker made up (or stole: ``keys``), so both the "no tag" and the "wrong tag" paths run.

The attacker listens through a ring buffer on Zenoh's side and reads it from its attack
thread.  Genuine messages are published with ``CongestionControl.BLOCK``, so a reader whose
queue in the router fills holds the run back: a Python callback competing for the GIL with
the attack loop could be that reader on a loaded host, and the test's duration would then
be the scheduler's, not the run's.  A slow reader is a denial of service of its own
(docs/security.md, threat model); these attacks are about what a run reports.  It hears
remote samples only, so the forged deliveries race the proxy's copies, not its own earlier
forgeries (which, fed back, kept a thousand races a round going for the whole run).

It races only the latest ``RACES_PER_ROUND`` genuine deliveries of each round: every forgery
costs each role that hears it a verify and a reject, so an unbounded queue would make the
test's duration grow with how far the attack thread fell behind, while a few dozen a round
already run every rejection path (next sequence number, wrong step, END_OF_STEP) many times.
"""

from __future__ import annotations

import collections
import contextlib
import json
import threading
import time

import numpy as np
import zenoh
from deploy_helpers import drain

from agentcomm.protocol.auth import RoleKeys, derive_role_keys, new_master, roster
from agentcomm.protocol.lockstep import EpisodeSpec, control
from agentcomm.wire import (
    BROADCAST,
    ENVIRONMENT,
    Encoding,
    Header,
    Kind,
    decode_control,
    encode_data,
)

RACES_PER_ROUND = 25
ESCAPES = "\x1b[2J\x1b[31mPWNED\x1b]0;owned\x07\u202eraw"


class Attacker:
    def __init__(self, session, run: str, n_agents: int = 4,
                 keys: RoleKeys | None = None) -> None:
        self.session, self.run = session, run
        self.base = f"agentcomm/{run}/"
        self.n = n_agents
        fake = new_master()  # keys no role has: well-formed trailers, wrong tags
        self.fakes = {label: derive_role_keys(fake, label, roster(n_agents))
                      for label in roster(n_agents)}
        self.stolen = keys
        self.lock = threading.Lock()
        self.spec: dict | None = None
        self.genuine: list[tuple[str, bytes]] = []
        self.tokens: list[str] = []
        self.races: collections.deque[tuple[str, bytes]] = collections.deque(
            maxlen=RACES_PER_ROUND)  # the latest genuine copies: see the module docstring
        self.reports: dict[str, dict] = {}
        self.sent: dict[str, int] = {}
        self.stop = threading.Event()
        self.heard = session.declare_subscriber(
            self.base + "**", zenoh.handlers.RingChannel(4096),
            allowed_origin=zenoh.Locality.REMOTE)
        self.subs = [self.heard,
                     session.liveliness().declare_subscriber(self.base + "alive/**",
                                                             self._alive, history=True)]
        self.thread = threading.Thread(target=self._loop, daemon=True)

    # -- what the attacker learns -----------------------------------------------------------
    def listen(self) -> None:
        """Take what the ring buffer holds (the oldest samples are gone if it filled)."""
        for sample in drain(self.heard):
            self._seen(sample)

    def _seen(self, sample) -> None:
        key = str(sample.key_expr)[len(self.base):]
        data = sample.payload.to_bytes()
        from agentcomm.protocol.framing import is_frame, unpack_frame
        try:
            msgs = unpack_frame(data) if is_frame(data) else [data]
        except Exception:  # noqa: BLE001 - garbage (maybe ours)
            return
        for m in msgs:
            try:
                header, body = decode_control(m)
            except Exception:  # noqa: BLE001 - DATA, or not decodable
                header, body = None, None
            with self.lock:
                if key == "ctl/start" and body is not None and "seed" in body:
                    self.spec = body
                if key.startswith("ctl/rejected/") and body is not None and "role" in body:
                    self.reports[f"{body['role']} {body['id']}"] = body
                elif key.split("/")[0] in ("tx", "rx", "obs", "ctl") and len(self.genuine) < 400:
                    if key.startswith(("ctl/rejected", "ctl/progress")):
                        continue
                    self.genuine.append((key, m))
                if key.startswith("rx/") and header is None:
                    self.races.append((key, m))  # a genuine copy, raced next round

    def _alive(self, sample) -> None:
        if sample.kind == zenoh.SampleKind.PUT:
            with self.lock:
                self.tokens.append(str(sample.key_expr))

    # -- forging ------------------------------------------------------------------------------
    def _put(self, key: str, message: bytes, signer: str, what: str) -> None:
        """``message`` unauthenticated, sealed with made-up keys, and with stolen ones."""
        full = self.base + key
        variants = [message, self.fakes[signer].seal(full, key, message)
                    if signer in self.fakes else message]
        if self.stolen is not None:
            try:
                variants.append(self.stolen.seal(full, key, message))
            except Exception:  # noqa: BLE001 - the stolen keys may not publish here
                stolen = self.stolen
                fake_as = RoleKeys(signer, stolen.pairs)  # its keys, claiming another role
                with contextlib.suppress(Exception):
                    variants.append(fake_as.seal(full, key, message))
        for v in variants:
            self.session.put(full, v)
        self.sent[what] = self.sent.get(what, 0) + len(variants)

    def _race(self, key: str, genuine: bytes) -> None:
        try:
            h = Header.unpack(genuine)
        except Exception:  # noqa: BLE001
            return
        if h.kind is not Kind.DATA:
            return
        forged = encode_data(sender=h.sender, receiver=h.receiver, stamp=h.stamp,
                             seq=(h.seq + 1) % 65536, copy=h.copy, episode=h.episode,
                             values=np.zeros(4, np.float32), encoding=Encoding.F32)
        self._put(key, forged, "proxy", "rx")
        eos = control(h.episode, h.stamp, BROADCAST, h.receiver, {"t": h.stamp, "n": 0},
                      kind=Kind.END_OF_STEP)
        self._put(key, eos, "proxy", "rx")

    def starts(self) -> None:
        with self.lock:
            spec = dict(self.spec) if self.spec else None
        if spec is None:
            return
        for ep in (spec["episode"], spec["episode"] + 1, spec["episode"] + 2, 1000):
            forged = EpisodeSpec(**{**spec, "episode": ep, "seed": spec["seed"] + 1,
                                    "settings": {**spec["settings"], "loss": 1.0}})
            msg = control(ep, 0, ENVIRONMENT, BROADCAST, forged.to_body())
            self._put("ctl/start", msg, "env", "start")

    def stop_and_error(self) -> None:
        self._put("ctl/stop", control(0, 0, ENVIRONMENT, BROADCAST, {}), "env", "stop")
        self._put("ctl/error", control(0, 0, ENVIRONMENT, BROADCAST,
                                       {"role": "env", "message": ESCAPES}), "env", "error")

    def tx(self) -> None:
        for node, key in ((0xFFFE, "tx/coordinator"), (1, "tx/1"), (2, "tx/2")):
            msg = encode_data(sender=node, receiver=0, stamp=0, seq=0, copy=0, episode=0,
                              values=np.ones(4, np.float32), encoding=Encoding.F32)
            self._put(key, msg, "coordinator" if node == 0xFFFE else f"agent-{node}", "tx")

    def liveliness(self) -> None:
        fake = self.session.liveliness().declare_token(self.base + "alive/agent/0/4242/beef")
        with self.lock:
            copies = [t for t in self.tokens if "/alive/" in t and "/4242/" not in t][:3]
        clones = [self.session.liveliness().declare_token(t) for t in copies]
        time.sleep(0.05)
        fake.undeclare()
        for c in clones:
            c.undeclare()
        self.sent["alive"] = self.sent.get("alive", 0) + 1 + len(clones)

    def rx(self) -> None:
        with self.lock:
            races = list(self.races)
            self.races.clear()
        for key, m in races:
            self._race(key, m)

    def replay(self) -> None:
        with self.lock:
            msgs = list(self.genuine[-40:])
        for key, m in msgs:
            self.session.put(self.base + key, m)
        self.sent["replay"] = self.sent.get("replay", 0) + len(msgs)

    def _loop(self) -> None:
        rounds = 0
        while not self.stop.wait(0.02):
            for attack in (self.listen, self.rx, self.starts, self.stop_and_error, self.tx,
                           self.replay):
                try:
                    attack()
                except Exception:  # noqa: BLE001 - the session closing at the end
                    return
            if rounds % 10 == 0:
                try:
                    self.liveliness()
                except Exception:  # noqa: BLE001
                    return
            rounds += 1

    def start(self) -> Attacker:
        self.thread.start()
        return self

    def close(self) -> None:
        self.stop.set()
        self.thread.join(timeout=10)
        for s in self.subs:
            with contextlib.suppress(Exception):
                s.undeclare()

    def rejected(self) -> dict[str, int]:
        """Rejections by kind, summed over the roles' published reports."""
        out: dict[str, int] = {}
        for body in self.reports.values():
            for k, v in body.get("counts", {}).items():
                out[k] = out.get(k, 0) + v
        return out


def doc_of(stdout: str) -> dict:
    return json.loads(stdout)
