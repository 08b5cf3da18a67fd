"""Check that a :class:`~agentcomm.core.Task` keeps the contract the benchmark relies on.

In the spirit of Gymnasium's ``check_env`` and PettingZoo's ``api_test`` / ``seed_test``: run a
task through every method of its interface on a few seeds and refuse it, with a message that
names the task, the method and what is wrong, when it does not keep the contract of
:mod:`agentcomm.core` and SPEC.md §2/§4:

* **API**: shapes and dtypes of ``reset / observe / sources / compose / act / advance / score``;
  message vectors ``(E, M, D)`` in [0, 1]; performance ``(E,)`` in [0, 100];
* **topology**: links name real messages and agents, no duplicate or self links, every link
  reachable from exactly one inbox slot;
* **purity**: ``act`` gives the same actions for the same inputs, and an agent acting alone (as
  a networked agent process does) gives the same actions as in the whole team;
* **seeding**: the same seeds give identical worlds and scores, different seeds different
  worlds; no draw may come from a global RNG;
* **determinism** of whole episodes through :func:`agentcomm.bench.runner.run_batch`, clean and
  impaired (twin runs are identical);
* **batch invariance**: an episode's result does not depend on which other episodes share its
  batch, nor on their order;
* **step count**: ``n_steps`` steps per episode (optionally the SPEC's count).

Usage::

    from agentcomm.checker import check_method, check_task
    from agentcomm.tasks import make_task
    check_task(make_task("nav"))          # raises TaskCheckError naming the problem
    check_method("mypkg.mymod:MyMethod")  # the same for a method (docs/methods.md)
    check_policy("mypkg.mymod:MyPolicy")  # and for an agent policy (docs/learning.md)

"""

from __future__ import annotations

import json
from collections.abc import Sequence
from typing import Any

import numpy as np

from agentcomm.core import Method, Policy, Task, Topology, World
from agentcomm.settings import ChannelSettings
from agentcomm.wire import BROADCAST, COORDINATOR, ENVIRONMENT

#: SPEC.md §4 episode lengths of the stock tasks.
SPEC_STEPS = {"cp": 20, "nav": 50, "search": 50}

#: An impaired condition used for the determinism and batch-invariance checks: it exercises
#: every rule of the channel at once, so a task whose messages are odd shows up there.
IMPAIRED = ChannelSettings(latency_ms=80, loss=0.3, async_steps=2, stale_steps=2, conflict=0.1,
                           bandwidth=0.5)


class TaskCheckError(AssertionError):
    """A task breaks the contract; the message names the task, the check and the problem."""


def _fail(task: Task, check: str, problem: str) -> None:
    raise TaskCheckError(f"task {getattr(task, 'name', type(task).__name__)!r} fails "
                         f"[{check}]: {problem}")


def _expect(cond: bool, task: Task, check: str, problem: str) -> None:
    if not cond:
        _fail(task, check, problem)


def _array(task: Task, check: str, value: Any, what: str) -> np.ndarray:
    if not isinstance(value, np.ndarray):
        _fail(task, check, f"{what} must be a numpy array, got {type(value).__name__}")
    return value


def _shape(task: Task, check: str, arr: np.ndarray, want: tuple, what: str) -> None:
    """``want`` entries of None match any size."""
    ok = arr.ndim == len(want) and all(
        w is None or a == w for a, w in zip(arr.shape, want, strict=True))
    if not ok:
        spec = "(" + ", ".join("*" if w is None else str(w) for w in want) + ")"
        _fail(task, check, f"{what} has shape {arr.shape}, expected {spec}")


def _numeric(task: Task, check: str, arr: np.ndarray, what: str) -> None:
    if not (np.issubdtype(arr.dtype, np.number) or arr.dtype == bool):
        _fail(task, check, f"{what} has dtype {arr.dtype}, expected a numeric dtype")
    if np.issubdtype(arr.dtype, np.floating) and not np.isfinite(arr).all():
        _fail(task, check, f"{what} contains NaN or infinity")


def _world_rows(world: World, i: int) -> dict[str, np.ndarray]:
    return {k: np.asarray(v)[i] for k, v in world.arrays.items()}


def _same_world(a: World, b: World) -> str | None:
    """None when equal, else the name of the first differing array."""
    if set(a.arrays) != set(b.arrays):
        return f"keys {sorted(a.arrays)} vs {sorted(b.arrays)}"
    for k in a.arrays:
        x, y = np.asarray(a.arrays[k]), np.asarray(b.arrays[k])
        if x.shape != y.shape or not np.array_equal(x, y, equal_nan=x.dtype.kind == "f"):
            return k
    return None


def _same_scores(a: dict[str, np.ndarray], b: dict[str, np.ndarray]) -> str | None:
    if set(a) != set(b):
        return f"keys {sorted(a)} vs {sorted(b)}"
    for k in a:
        if not np.array_equal(np.asarray(a[k]), np.asarray(b[k]), equal_nan=True):
            return k
    return None


# ---------------------------------------------------------------------------------------------

def check_topology(task: Task) -> None:
    topo = task.topology
    c = "topology"
    _expect(isinstance(topo, Topology), task, c,
            f"topology must be an agentcomm.core.Topology, got {type(topo).__name__}")
    _expect(topo.n_agents == task.n_agents, task, c,
            f"topology has {topo.n_agents} agents but the task {task.n_agents}")
    _expect(topo.n_messages >= 1, task, c, "no messages: a task must have at least one")
    senders = set(range(task.n_agents)) | {COORDINATOR, ENVIRONMENT}
    for m, s in enumerate(topo.message_sender):
        _expect(s in senders and s != BROADCAST, task, c,
                f"message {m} has sender {s}: not an agent id 0..{task.n_agents - 1}, the "
                "coordinator or the environment")
    pairs = [(s, r) for s, r, _ in topo.links]
    dup = {p for p in pairs if pairs.count(p) > 1}
    _expect(not dup, task, c, f"duplicate links {sorted(dup)}: each (sender, receiver) pair must "
            "appear once (the channel keys its draws by the pair)")
    self_links = [p for p in pairs if p[0] == p[1]]
    _expect(not self_links, task, c, f"self links {self_links}: an agent does not message itself")
    table = topo.inbox_links
    _expect(table.shape[0] == task.n_agents, task, c,
            f"inbox table has {table.shape[0]} rows for {task.n_agents} agents")
    listed = sorted(int(i) for i in table.reshape(-1) if i >= 0)
    _expect(listed == list(range(topo.n_links)), task, c,
            "inbox table does not list every link exactly once")
    for r in range(task.n_agents):
        for i in table[r]:
            if i >= 0:
                _expect(topo.links[i][1] == r, task, c,
                        f"link {i} is in agent {r}'s inbox but goes to {topo.links[i][1]}")


def check_api(task: Task, seeds: Sequence[int]) -> None:
    """One episode batch stepped by hand, every return value checked."""
    for attr in ("n_steps", "n_agents", "dim"):
        v = getattr(task, attr, None)
        _expect(isinstance(v, (int, np.integer)) and not isinstance(v, bool) and v >= 1, task,
                "attributes", f"{attr} must be a positive int, got {v!r}")
    _expect(isinstance(task.name, str) and task.name != "task", task, "attributes",
            f"name must be set to the task's registry name, got {task.name!r}")
    try:
        json.dumps(task.settings())
    except (TypeError, ValueError) as exc:
        _fail(task, "settings", f"settings() must be JSON-serialisable: {exc}")
    s = task.settings()
    _expect(isinstance(s, dict) and s.get("n_agents") == task.n_agents
            and s.get("n_steps") == task.n_steps, task, "settings",
            f"settings() must record n_agents and n_steps, got {s!r}")

    seeds_arr = np.asarray(seeds, dtype=np.int64)
    e, n, m, d = len(seeds_arr), task.n_agents, task.topology.n_messages, task.dim
    world = task.reset(seeds_arr)
    _expect(isinstance(world, World), task, "reset",
            f"reset must return an agentcomm.core.World, got {type(world).__name__}")
    _expect(np.array_equal(np.asarray(world.seeds), seeds_arr), task, "reset",
            "world.seeds must be the seeds reset was given")
    # Axis 0 is the episodes; a per-seed cache (one row per distinct seed, as CP keeps its
    # sensing draws, since a sweep repeats the same seeds) is accepted too.
    n_uniq = len(np.unique(seeds_arr))
    for k, v in world.arrays.items():
        v = _array(task, "reset", v, f"world[{k!r}]")
        _expect(v.ndim >= 1 and v.shape[0] in (e, n_uniq), task, "reset",
                f"world[{k!r}] has shape {v.shape}: axis 0 must be the {e} episodes "
                f"(or the {n_uniq} distinct seeds, for a per-seed cache)")

    agents = np.arange(n)
    rng = np.random.default_rng(0)  # only to build a test input, never inside the task
    a_dim = None
    for t in range(task.n_steps):
        obs = _array(task, "observe", task.observe(world, t), "observe(world, t)")
        _shape(task, "observe", obs, (e, n, None), "observe(world, t)")
        _numeric(task, "observe", obs, "observe(world, t)")
        src = _array(task, "sources", task.sources(world, obs, t), "sources(world, obs, t)")
        _shape(task, "sources", src, (e, m, None), "sources(world, obs, t)")
        vec = _array(task, "compose", task.compose(src), "compose(sources)")
        _shape(task, "compose", vec, (e, m, d), "compose(sources)")
        _expect(np.issubdtype(vec.dtype, np.floating), task, "compose",
                f"compose must return floats (float32 on the wire), got {vec.dtype}")
        _numeric(task, "compose", vec, "compose(sources)")
        _expect(bool(((vec >= 0) & (vec <= 1)).all()), task, "compose",
                f"message vectors must lie in [0, 1] (step {t}: min {vec.min()}, "
                f"max {vec.max()})")
        # A received view: a mix of the messages' vectors and noise, in [0, 1].
        recv = np.zeros((e, n, d), np.float32)
        for _, rcv, mi in task.topology.links:
            recv[:, rcv] = np.maximum(recv[:, rcv], vec[:, mi])
        if t % 3 == 2:
            recv = np.where(rng.random(recv.shape) < 0.05, np.float32(1.0), recv)
        obs_before, recv_before = obs.copy(), recv.copy()
        act = _array(task, "act", task.act(obs, recv, seeds_arr, agents, t),
                     "act(obs, received, seeds, agents, t)")
        _expect(np.array_equal(obs, obs_before) and np.array_equal(recv, recv_before), task,
                "act", f"act modified its inputs in place (step {t}): they belong to the caller")
        _shape(task, "act", act, (e, n, None), "act(...)")
        _numeric(task, "act", act, "act(...)")
        if a_dim is None:
            a_dim = act.shape[2]
        _expect(act.shape[2] == a_dim, task, "act",
                f"action width changed from {a_dim} to {act.shape[2]} at step {t}")
        again = task.act(obs.copy(), recv.copy(), seeds_arr.copy(), agents.copy(), t)
        _expect(np.array_equal(act, again), task, "act",
                f"act is not pure: the same inputs gave different actions at step {t}")
        # An agent acting alone (a networked agent process) acts as it does in the team.
        for a in ({0, n - 1} if n > 1 else {0}):
            one = task.act(obs[:, a : a + 1], recv[:, a : a + 1], seeds_arr, agents[a : a + 1], t)
            _expect(np.array_equal(np.asarray(one), act[:, a : a + 1]), task, "act",
                    f"agent {a} acting alone gives other actions than in the whole team "
                    f"(step {t}): act must depend only on each agent's own inputs and id")
        ret = task.advance(world, act, t)
        _expect(ret is None, task, "advance", "advance must update the world in place and "
                "return None")
    scores = task.score(world)
    _check_scores(task, scores, e)


def _check_scores(task: Task, scores: Any, e: int) -> None:
    _expect(isinstance(scores, dict) and "performance" in scores, task, "score",
            f"score must return a dict with 'performance', got {scores!r:.200}")
    for k, v in scores.items():
        v = _array(task, "score", v, f"score()[{k!r}]")
        _shape(task, "score", v, (e,), f"score()[{k!r}]")
        _numeric(task, "score", v, f"score()[{k!r}]")
    perf = scores["performance"]
    _expect(bool(((perf >= 0) & (perf <= 100)).all()), task, "score",
            f"performance must be a percentage in [0, 100], got {perf.min()}..{perf.max()}")


def check_seeding(task: Task, seeds: Sequence[int]) -> None:
    seeds_arr = np.asarray(seeds, dtype=np.int64)
    a, b = task.reset(seeds_arr), task.reset(seeds_arr.copy())
    diff = _same_world(a, b)
    _expect(diff is None, task, "seeding",
            f"reset with the same seeds gave different worlds (world[{diff!r}]): draws must "
            "come from agentcomm.draws keyed by the seed, not from a global RNG")
    # Per-episode rows of a world must differ between different seeds.
    uniq = sorted(set(int(s) for s in seeds_arr))
    if len(uniq) < 2:
        return
    w = task.reset(np.asarray(uniq, dtype=np.int64))
    rows = [_world_rows(w, i) for i in range(len(uniq))]
    for i in range(len(uniq)):
        for j in range(i + 1, len(uniq)):
            same = all(np.array_equal(rows[i][k], rows[j][k]) for k in rows[i])
            _expect(not same, task, "seeding",
                    f"seeds {uniq[i]} and {uniq[j]} gave identical worlds")


def _method(method: str | Method) -> Method:
    if isinstance(method, Method):
        return method
    from agentcomm.methods import make_method

    return make_method(method)


def check_episodes(task: Task, seeds: Sequence[int], method: str | Method = "full",
                   expected_steps: int | None = None) -> None:
    """Whole episodes through the runner: step count, twin runs, batch invariance."""
    from agentcomm.bench.runner import run_batch

    seeds_arr = np.asarray(seeds, dtype=np.int64)
    e = len(seeds_arr)
    if expected_steps is not None:
        _expect(task.n_steps == expected_steps, task, "steps",
                f"n_steps is {task.n_steps}, SPEC.md §4 says {expected_steps}")
    # Count the steps the runner takes: observe is called once per step.
    calls = []
    observe = task.observe

    def counting(world, step):
        calls.append(step)
        return observe(world, step)

    task.observe = counting  # type: ignore[method-assign]
    try:
        first = run_batch(task, _method(method), [ChannelSettings()] * e, seeds_arr)
    finally:
        del task.observe
    _expect(calls == list(range(task.n_steps)), task, "steps",
            f"an episode must run steps 0..{task.n_steps - 1} once each, ran {calls[:5]}...")
    _check_scores(task, first.scores, e)

    for label, ch in (("clean", ChannelSettings()), ("impaired", IMPAIRED)):
        runs = [run_batch(task, _method(method), [ch] * e, seeds_arr) for _ in range(2)]
        diff = _same_scores(runs[0].scores, runs[1].scores)
        _expect(diff is None, task, "determinism",
                f"two identical {label} runs gave different {diff!r}: episodes must be a pure "
                "function of the seed and settings")
        ref = runs[0].scores
        # The first and last episode alone, and the batch reversed, give the same results.
        for i in sorted({0, e - 1}):
            alone = run_batch(task, _method(method), [ch], seeds_arr[i : i + 1]).scores
            for k in ref:
                _expect(np.array_equal(alone[k], ref[k][i : i + 1]), task, "batch invariance",
                        f"episode with seed {seeds_arr[i]} ({label}) scores {k}="
                        f"{alone[k][0]!r} alone but {ref[k][i]!r} in a batch of {e}")
        rev = run_batch(task, _method(method), [ch] * e, seeds_arr[::-1]).scores
        for k in ref:
            _expect(np.array_equal(rev[k][::-1], ref[k]), task, "batch invariance",
                    f"reversing the batch order changed {k!r} ({label})")
        # A sweep batches the same seeds many times over (and mixes conditions): each copy of
        # an episode, next to a clean twin, must score as it does alone.
        mixed = run_batch(task, _method(method), [ch] * e + [ChannelSettings()] * e,
                          np.concatenate([seeds_arr, seeds_arr])).scores
        clean = ref if label == "clean" else None
        for k in ref:
            _expect(np.array_equal(mixed[k][:e], ref[k]), task, "batch invariance",
                    f"{k!r} ({label}) changed when the batch also held clean episodes with the "
                    "same seeds")
            if clean is not None:
                _expect(np.array_equal(mixed[k][e:], ref[k]), task, "batch invariance",
                        f"{k!r} differs between two copies of the same episode in one batch")
    # Different seeds should not all give the very same episode.
    if len(set(int(s) for s in seeds_arr)) > 1:
        worlds = task.reset(seeds_arr)
        _expect(_same_world(worlds, task.reset(seeds_arr[::-1])) is not None, task, "seeding",
                "reset gives the same world whatever the seed")


class MethodCheckError(AssertionError):
    """A method breaks the contract; the message names the method, the check and the problem."""


def _mfail(method: Any, check: str, problem: str) -> None:
    raise MethodCheckError(f"method {getattr(method, 'name', type(method).__name__)!r} fails "
                           f"[{check}]: {problem}")


def check_method(method: str | Method, task: str | Task = "cp",
                 seeds: Sequence[int] = (42, 43, 44, 45)) -> list[str]:
    """Check a communication method against the contract of docs/methods.md.

    Steps ``task`` (default CP: several senders per receiver) by hand through an impaired
    channel and checks every ``encode`` and ``decode`` result (types, shapes, dtypes, ranges,
    declared copies), purity of ``encode``, twin-run determinism and batch invariance of whole
    episodes.  Raises :class:`MethodCheckError`; returns the names of the checks passed.
    """
    from agentcomm.bench.runner import run_batch
    from agentcomm.channel import Channel
    from agentcomm.core import EncodeContext, Outgoing
    from agentcomm.tasks import make_task

    m = _method(method)
    if not isinstance(m, Method):
        raise MethodCheckError(f"{m!r} is not an agentcomm.core.Method")
    t = make_task(task) if isinstance(task, str) else task
    copies = m.copies
    if not isinstance(copies, (int, np.integer)) or isinstance(copies, bool) or copies < 0:
        _mfail(m, "attributes", f"copies must be an int >= 0, got {copies!r}")
    try:
        json.dumps(m.params())
    except (TypeError, ValueError) as exc:
        _mfail(m, "params", f"params() must be JSON-serialisable: {exc}")
    seeds_arr = np.asarray(seeds, dtype=np.int64)
    e, n, d = len(seeds_arr), t.n_agents, t.dim
    n_msg = t.topology.n_messages
    settings = [IMPAIRED] * e
    world = t.reset(seeds_arr)
    channel = Channel(settings, seeds_arr, t.topology, t.n_steps, max(copies, 1), d)
    slots = t.topology.inbox_links.shape[1]
    state = m.init_state(e, n, slots, d)
    budgets = (channel.params.budget_bits, np.full(e, 12_800.0))
    for step in range(t.n_steps):
        obs = t.observe(world, step)
        vec = t.compose(t.sources(world, obs, step))
        for budget in budgets:
            ctx = EncodeContext(step=step, budget_bits=budget)
            before = vec.copy()
            out = m.encode(vec, ctx)
            if not np.array_equal(vec, before):
                _mfail(m, "encode", "encode modified its input vectors in place")
            if not isinstance(out, Outgoing):
                _mfail(m, "encode", f"encode must return an Outgoing, got {type(out).__name__}")
            for name in ("content", "sent", "n", "bits"):
                if not isinstance(getattr(out, name), np.ndarray):
                    _mfail(m, "encode", f"Outgoing.{name} must be a numpy array")
            if out.content.shape != (e, n_msg, d) or out.content.dtype != np.float32:
                _mfail(m, "encode", f"Outgoing.content must be float32 {(e, n_msg, d)}, got "
                       f"{out.content.dtype} {out.content.shape}")
            c = out.sent.shape[-1] if out.sent.ndim == 3 else -1
            for name in ("sent", "n", "bits"):
                a = getattr(out, name)
                if a.ndim != 3 or a.shape[:2] != (e, n_msg) or a.shape[2] != c:
                    _mfail(m, "encode", f"Outgoing.{name} has shape {a.shape}, expected "
                           f"({e}, {n_msg}, copies)")
            if out.sent.dtype != bool:
                _mfail(m, "encode", f"Outgoing.sent must be bool, got {out.sent.dtype}")
            if c > copies:
                _mfail(m, "encode", f"sent {c} copies per link but declares copies={copies}")
            sent = out.sent
            if sent.any():
                if not ((out.n[sent] >= 0) & (out.n[sent] <= d)).all():
                    _mfail(m, "encode", f"Outgoing.n must be 0..{d} for sent copies")
                if not np.isin(out.bits[sent], (4, 32)).all():
                    _mfail(m, "encode", "Outgoing.bits must be 4 or 32 for sent copies, got "
                           f"{sorted(set(out.bits[sent].tolist()))}")
            if not (np.isfinite(out.content).all() and (out.content >= 0).all()
                    and (out.content <= 1).all()):
                _mfail(m, "encode", "Outgoing.content must be finite and in [0, 1]")
            again = m.encode(vec.copy(), ctx)
            if not all(np.array_equal(getattr(out, k), getattr(again, k))
                       for k in ("content", "sent", "n", "bits")):
                _mfail(m, "encode", f"encode is not pure: the same inputs gave other copies "
                       f"(step {step})")
        out = m.encode(vec, EncodeContext(step=step, budget_bits=budgets[0]))
        channel.transmit(step, out)
        received = m.decode(state, channel.inbox(channel.deliver(step)), step)
        if not isinstance(received, np.ndarray) or received.shape != (e, n, d):
            _mfail(m, "decode", f"decode must return an array of shape {(e, n, d)}, got "
                   f"{getattr(received, 'shape', type(received).__name__)}")
        if not (np.isfinite(received).all() and (received >= 0).all()
                and (received <= 1).all()):
            _mfail(m, "decode", f"the received view must be finite and in [0, 1] (step {step})")
        t.advance(world, t.act(obs, received, seeds_arr, np.arange(n), step), step)

    for label, ch in (("clean", ChannelSettings()), ("impaired", IMPAIRED)):
        a = run_batch(t, _method(method), [ch] * e, seeds_arr)
        b = run_batch(t, _method(method), [ch] * e, seeds_arr)
        if _same_scores(a.scores, b.scores) is not None or not np.array_equal(
                a.wire_bytes_per_step, b.wire_bytes_per_step):
            _mfail(m, "determinism", f"two identical {label} runs differ: no global RNG, no "
                   "state outside init_state")
        for i in range(e):
            alone = run_batch(t, _method(method), [ch], seeds_arr[i : i + 1])
            if not np.array_equal(alone.scores["performance"], a.scores["performance"][i : i + 1]):
                _mfail(m, "batch invariance", f"episode with seed {seeds_arr[i]} ({label}) "
                       "scores differently alone and in a batch: row e of the outputs may "
                       "depend only on row e of the inputs and state")
    return ["attributes", "encode", "decode", "determinism", "batch invariance"]


class PolicyCheckError(AssertionError):
    """A policy breaks the contract; the message names the policy, the check and the problem."""


def _pfail(policy: Any, check: str, problem: str) -> None:
    raise PolicyCheckError(f"policy {getattr(policy, 'name', type(policy).__name__)!r} fails "
                           f"[{check}]: {problem}")


def check_policy(policy: str | Policy, task: str | Task = "nav", method: str | Method = "full",
                 seeds: Sequence[int] = (42, 43, 44, 45)) -> list[str]:
    """Check an agent policy (``--policy``) against the contract of :class:`core.Policy`.

    Steps ``task`` by hand through an impaired channel with ``method`` and checks every
    ``act``: the scripted policy's action layout (shape, integer moves 0..4 or finite maps),
    inputs left alone, purity, row-wise independence (an agent alone, as a networked agent
    process acts, and an episode alone act as in the whole batch), then twin-run determinism
    of whole episodes.  Raises :class:`PolicyCheckError`; returns the names of the checks.
    """
    from agentcomm.bench.runner import run_batch
    from agentcomm.channel import Channel
    from agentcomm.core import EncodeContext, PolicyInput
    from agentcomm.tasks import make_task
    from agentcomm.tasks.directed import DirectedTask
    from agentcomm.tasks.policy import MessageAges, make_policy

    p = make_policy(policy) if isinstance(policy, str) else policy
    if not isinstance(p, Policy):
        raise PolicyCheckError(f"{p!r} is not an agentcomm.core.Policy")
    try:
        json.dumps(p.params())
    except (TypeError, ValueError) as exc:
        _pfail(p, "params", f"params() must be JSON-serialisable: {exc}")
    t = make_task(task) if isinstance(task, str) else task
    m = _method(method)
    seeds_arr = np.asarray(seeds, dtype=np.int64)
    e, n, d = len(seeds_arr), t.n_agents, t.dim
    world = t.reset(seeds_arr)
    channel = Channel([IMPAIRED] * e, seeds_arr, t.topology, t.n_steps, m.copies, d)
    slots = t.topology.inbox_links.shape[1]
    state = m.init_state(e, n, slots, d)
    ages = MessageAges(e, n, slots)
    agents = np.arange(n)
    moves = isinstance(t, DirectedTask)
    for step in range(t.n_steps):
        obs = t.observe(world, step)
        out = m.encode(t.compose(t.sources(world, obs, step)),
                       EncodeContext(step=step, budget_bits=channel.params.budget_bits))
        channel.transmit(step, out)
        inbox = channel.inbox(channel.deliver(step))
        received = m.decode(state, inbox, step)
        age = ages.update(inbox, step)
        x = PolicyInput(obs, received, seeds_arr, agents, step, age if p.uses_age else None)
        want = t.act(obs, received, seeds_arr, agents, step)
        before = (obs.copy(), received.copy(), age.copy())
        a = p.act(t, x)
        if not isinstance(a, np.ndarray):
            _pfail(p, "act", f"act must return a numpy array, got {type(a).__name__}")
        if a.shape != want.shape:
            _pfail(p, "act", f"actions have shape {a.shape}, the task needs {want.shape} "
                   "(E episodes, n agents, the task's action width)")
        if not all(np.array_equal(u, v) for u, v in zip(before, (obs, received, age),
                                                        strict=True)):
            _pfail(p, "act", f"act modified its inputs in place (step {step})")
        if moves:
            if not np.issubdtype(a.dtype, np.integer) or a.min() < 0 or a.max() > 4:
                _pfail(p, "act", f"moves must be integers 0..4, got {a.dtype} "
                       f"{a.min()}..{a.max()} at step {step}")
        elif not (np.issubdtype(a.dtype, np.floating) and np.isfinite(a).all()):
            _pfail(p, "act", f"maps must be finite floats, got {a.dtype} at step {step}")
        again = p.act(t, PolicyInput(obs.copy(), received.copy(), seeds_arr.copy(),
                                     agents.copy(), step, x.age))
        if not np.array_equal(a, again):
            _pfail(p, "purity", f"the same inputs gave other actions at step {step}: no "
                   "global RNG and no state across calls")
        for i in sorted({0, n - 1}):
            one = p.act(t, PolicyInput(obs[:, i : i + 1], received[:, i : i + 1], seeds_arr,
                                       agents[i : i + 1], step,
                                       None if x.age is None else x.age[:, i : i + 1]))
            if not np.array_equal(np.asarray(one), a[:, i : i + 1]):
                _pfail(p, "row independence", f"agent {i} acting alone acts otherwise than "
                       f"in the team (step {step}): an agent process acts alone")
        last = p.act(t, PolicyInput(obs[-1:], received[-1:], seeds_arr[-1:], agents, step,
                                    None if x.age is None else x.age[-1:]))
        if not np.array_equal(np.asarray(last), a[-1:]):
            _pfail(p, "row independence", f"episode {seeds_arr[-1]} alone acts otherwise than "
                   f"in a batch of {e} (step {step})")
        t.advance(world, a, step)
    runs = [run_batch(t, m, [IMPAIRED] * e, seeds_arr, policy=p).scores for _ in range(2)]
    if _same_scores(*runs) is not None:
        _pfail(p, "determinism", "two identical impaired runs gave different scores")
    return ["params", "act", "purity", "row independence", "determinism"]


def check_task(task: Task | str, seeds: Sequence[int] = (42, 43, 44, 45),
               method: str | Method = "full", expected_steps: int | None = None) -> list[str]:
    """Run every check on ``task`` (a Task, or a registry name); raise
    :class:`TaskCheckError` at the first problem.

    ``seeds``: episode seeds to use (at least two distinct ones for the seeding checks).
    ``method``: the communication method the whole-episode checks run with.
    ``expected_steps``: if given, the episode length SPEC.md requires (see :data:`SPEC_STEPS`).
    Returns the names of the checks passed.
    """
    if isinstance(task, str):
        from agentcomm.tasks import make_task

        task = make_task(task)
    if not isinstance(task, Task):
        raise TaskCheckError(f"{task!r} is not an agentcomm.core.Task")
    seeds = [int(s) for s in seeds]
    if len(seeds) < 1:
        raise ValueError("check_task needs at least one seed")
    check_topology(task)
    check_api(task, seeds)
    check_seeding(task, seeds)
    check_episodes(task, seeds, method, expected_steps)
    return ["topology", "api", "seeding", "steps", "determinism", "batch invariance"]


__all__ = ["IMPAIRED", "SPEC_STEPS", "MethodCheckError", "PolicyCheckError", "TaskCheckError",
           "check_api", "check_episodes", "check_method", "check_policy", "check_seeding",
           "check_task", "check_topology"]
