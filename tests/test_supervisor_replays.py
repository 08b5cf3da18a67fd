"""``up``'s supervisor against replayed environment messages, in virtual time.

Anyone on a run's network can republish the environment's ``ctl`` messages verbatim, and
their tags stay valid.  A replay must not count as a sign of life: the environment's
silence is how ``up`` notices a stuck or vanished environment (one on another host
especially, whose process it cannot poll), and a replayed heartbeat every few seconds
would hide it for ever.  Nor may a replay undo what came after it.
"""

from __future__ import annotations

from agentcomm.bench.conditions import BenchSettings
from agentcomm.protocol.clock import VirtualClock
from agentcomm.protocol.lockstep import control
from agentcomm.protocol.watch import SILENCE_MARGIN_S
from agentcomm.roles.supervisor import Supervisor, UpOptions
from agentcomm.wire import BROADCAST, ENVIRONMENT

TIMEOUT = 10.0


def _supervisor(tmp_path) -> tuple[Supervisor, VirtualClock]:
    settings = BenchSettings.from_dict({"tasks": ["nav"], "methods": ["full"],
                                        "episodes": 2})
    sup = Supervisor(UpOptions(settings=settings, run="replays", timeout=TIMEOUT),
                     logdir=tmp_path)
    clock = VirtualClock()
    sup.watch.clock = clock
    sup.watch.heard()
    return sup, clock


def _beat(n: int, inflight: list[list[int]], pid: int = 4242) -> bytes:
    return control(0, 0, ENVIRONMENT, BROADCAST, {"beat": n, "pid": pid, "done": 0,
                                                  "total": 2, "inflight": inflight})


def _silent_verdict(sup: Supervisor):
    return sup.watch.judge([], env_local=False, env_exit=None)


def test_a_replayed_heartbeat_keeps_no_silent_environment_alive(tmp_path) -> None:
    sup, clock = _supervisor(tmp_path)
    key = "agentcomm/replays/ctl/progress"
    first, second = _beat(1, [[0, 3]]), _beat(2, [[0, 4]])
    sup.on_ctl(key, first)
    sup.on_ctl(key, second)
    assert sup.watch.inflight == [[0, 4]]
    # The environment goes silent; an attacker replays its two heartbeats every second.
    for _ in range(int(TIMEOUT + SILENCE_MARGIN_S) + 2):
        clock.advance(1.0)
        sup.on_ctl(key, first)
        sup.on_ctl(key, second)
    assert sup.watch.inflight == [[0, 4]], "a replay put the run back to an older step"
    verdict = _silent_verdict(sup)
    assert verdict is not None and not verdict.ok
    assert "no word from the environment" in verdict.message
    assert "during episode 0 at step 4" in verdict.message


def test_new_heartbeats_are_signs_of_life_and_a_new_environment_counts_afresh(
        tmp_path) -> None:
    sup, clock = _supervisor(tmp_path)
    key = "agentcomm/replays/ctl/progress"
    for n in range(1, 40):  # 39 s of heartbeats, one a second: never silent
        clock.advance(1.0)
        sup.on_ctl(key, _beat(n, [[1, n]]))
        assert _silent_verdict(sup) is None
    assert sup.watch.inflight == [[1, 39]]
    # A restarted environment (another pid) counts its beats from 1 again.
    clock.advance(1.0)
    sup.on_ctl(key, _beat(1, [[1, 0]], pid=4343))
    assert sup.watch.inflight == [[1, 0]]


def test_a_replayed_result_or_failure_is_taken_once(tmp_path) -> None:
    sup, clock = _supervisor(tmp_path)
    record = {"task": "nav", "method": "full", "impairment": "clean", "level": None,
              "severity": None, "condition": "clean", "episode": 0, "seed": 1,
              "performance": 100.0, "precision": None, "recall": None,
              "messages_per_step": 4.0, "payload_bits_per_step": 256.0,
              "wire_bytes_per_step": 200.0, "sent_fraction": 1.0}
    result = control(0, 60, ENVIRONMENT, BROADCAST, {"record": record})
    failed = control(1, 7, ENVIRONMENT, BROADCAST, {"step": 7})
    sup.on_ctl("agentcomm/replays/ctl/result", result)
    sup.on_ctl("agentcomm/replays/ctl/failed", failed)
    heard = sup.watch.last_heard
    clock.advance(5.0)
    for _ in range(3):
        sup.on_ctl("agentcomm/replays/ctl/result", result)
        sup.on_ctl("agentcomm/replays/ctl/failed", failed)
    assert list(sup.records) == [0]
    assert sup.watch.failed == [[1, 7]]
    assert sup.watch.last_heard == heard
