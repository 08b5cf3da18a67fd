"""Methods (SPEC.md §5): what each sends, how each reads, the load it causes, and user methods."""

from __future__ import annotations

import sys
from pathlib import Path

import msgpack
import numpy as np
import pytest

from agentcomm.bench.runner import run_batch
from agentcomm.channel import Channel
from agentcomm.core import EncodeContext, Inbox, Method, Topology
from agentcomm.methods import (
    METHODS,
    CompressedComm,
    EventTriggered,
    FullComm,
    NoComm,
    ResilientComm,
    make_method,
)
from agentcomm.settings import ChannelSettings
from agentcomm.tasks import make_task
from agentcomm.wire import Encoding, decode_data, encode_data, wire_size

ROOT = Path(__file__).resolve().parents[1]
CTX = EncodeContext(step=0, budget_bits=np.array([np.inf, np.inf]))
F32_MSG = wire_size(400, Encoding.F32)
Q4_MSG = wire_size(400, Encoding.Q4)


@pytest.fixture
def importable_tests(monkeypatch):
    """Make ``tests.fixtures`` importable the way a user's package would be."""
    monkeypatch.syspath_prepend(str(ROOT))
    for mod in [m for m in sys.modules if m == "tests" or m.startswith("tests.")]:
        monkeypatch.delitem(sys.modules, mod)


def vectors(e=2, m=3, d=400, seed=0):
    rng = np.random.default_rng(seed)
    return rng.random((e, m, d)).astype(np.float32)


def inbox(present, stamp, content, stale=None):
    present = np.asarray(present, bool)
    content = np.asarray(content, np.float32)
    return Inbox(present=present, stamp=np.asarray(stamp, np.int64),
                 stale=np.zeros_like(present) if stale is None else np.asarray(stale, bool),
                 n=np.where(present, content.shape[-1], 0), content=content)


# ------------------------------------------------------------------------------- senders

def test_full_sends_one_float32_copy_of_400_every_step():
    v = vectors()
    out = FullComm().encode(v, CTX)
    assert out.sent.shape == (2, 3, 1) and out.sent.all()
    assert (out.n == 400).all() and (out.bits == 32).all()
    assert int((out.n * out.bits)[0, 0, 0]) == 12_800
    np.testing.assert_array_equal(out.content, v)
    assert FullComm.copies == 1


def test_compressed_quantizes_to_15_levels_4_bits():
    v = vectors()
    v[0, 0, :5] = [-0.2, 1.7, 0.5, 1 / 30, 0.999]
    out = CompressedComm().encode(v, CTX)
    assert (out.bits == 4).all() and (out.n == 400).all() and out.sent.all()
    assert int((out.n * out.bits)[0, 0, 0]) == 1_600
    want = (np.round(np.clip(v.astype(np.float64), 0, 1) * 15) / 15).astype(np.float32)
    np.testing.assert_allclose(out.content, want, atol=1e-7)
    assert set(np.unique(np.round(out.content * 15).astype(int))) <= set(range(16))
    assert out.content[0, 0, 0] == 0 and out.content[0, 0, 1] == 1
    # two elements per byte on the wire: a real DATA message is the size the channel counts
    msg = encode_data(sender=1, receiver=2, stamp=0, seq=0, copy=0, episode=0,
                      values=out.content[0, 0], encoding=Encoding.Q4)
    assert len(msg) == Q4_MSG
    assert len(msgpack.unpackb(msg[22:])["p"]) == 200          # 400 elements in 200 bytes
    np.testing.assert_array_equal(decode_data(msg).values, out.content[0, 0])
    full = encode_data(sender=1, receiver=2, stamp=0, seq=0, copy=0, episode=0,
                       values=v[0, 0], encoding=Encoding.F32)
    assert len(full) == F32_MSG and len(msgpack.unpackb(full[22:])["p"]) == 1600


def test_event_sends_only_above_l1_threshold():
    v = np.zeros((1, 5, 400), np.float32)
    v[0, 1, 0] = 0.5            # L1 = 0.5: not above
    v[0, 2, :2] = 0.26          # L1 = 0.52: sent
    v[0, 3, 7] = 1.0            # one-hot: sent
    v[0, 4, :] = 0.001          # L1 = 0.4: not sent
    out = EventTriggered().encode(v, CTX)
    assert out.sent[0, :, 0].tolist() == [False, False, True, True, False]
    assert (out.bits == 32).all() and (out.n == 400).all()
    assert EventTriggered(threshold=0.3).encode(v, CTX).sent[0, :, 0].tolist() == [
        False, True, True, True, True]
    with pytest.raises(ValueError, match="threshold"):
        EventTriggered(threshold=-1)


def test_resilient_sends_redundant_copies():
    out = ResilientComm().encode(vectors(), CTX)
    assert out.sent.shape == (2, 3, 2) and out.sent.all()
    assert (out.n == 400).all() and (out.bits == 32).all()
    assert ResilientComm(redundancy=3).encode(vectors(), CTX).sent.shape == (2, 3, 3)
    # budget-aware: copies shaped to floor(B / (k * 32))
    ctx = EncodeContext(step=0, budget_bits=np.array([12_800.0, 25_600.0]))
    out = ResilientComm().encode(vectors(), ctx)
    assert out.n[0].tolist() == [[200, 200]] * 3 and out.n[1].tolist() == [[400, 400]] * 3


def test_no_comm_sends_nothing():
    out = NoComm().encode(vectors(), CTX)
    assert out.sent.shape == (2, 3, 0) and NoComm.copies == 0
    res = run_batch(make_task("nav"), NoComm(), [ChannelSettings()] * 3, [42, 43, 44])
    for a in (res.messages_per_step, res.payload_bits_per_step, res.wire_bytes_per_step,
              res.sent_fraction):
        assert (a == 0).all()


# ------------------------------------------------------------------------------- receivers

def test_stateless_uses_only_this_steps_delivery():
    m = FullComm()
    state = m.init_state(1, 2, 3, 4)
    c = np.zeros((1, 2, 3, 4), np.float32)
    c[0, 0, 0] = [1, 0, 0, 0.2]
    c[0, 0, 2] = [0, 0.5, 0, 0.7]
    present = np.zeros((1, 2, 3), bool)
    present[0, 0, [0, 2]] = True
    got = m.decode(state, inbox(present, np.zeros((1, 2, 3)), c), 0)
    np.testing.assert_array_equal(got[0, 0], np.float32([1, 0.5, 0, 0.7]))   # max over senders
    np.testing.assert_array_equal(got[0, 1], 0)
    # nothing delivered next step: nothing known
    got = m.decode(state, inbox(np.zeros((1, 2, 3)), np.zeros((1, 2, 3)),
                                np.zeros((1, 2, 3, 4))), 1)
    assert not got.any()


def _resilient_step(m, state, present, stamp, content, step):
    return m.decode(state, inbox(np.array(present)[None, None], np.array(stamp)[None, None],
                                 np.array(content, np.float32)[None, None]), step)[0, 0]


def test_resilient_buffer_replaced_only_by_newer_timestamp():
    m = ResilientComm(lam=0.0)
    s = m.init_state(1, 1, 2, 3)
    a, b, c = [1, 0, 0], [0, 1, 0], [0, 0, 1]
    z = [0, 0, 0]
    out = _resilient_step(m, s, [True, False], [10, 0], [a, z], 10)
    np.testing.assert_array_equal(out, a)
    # an older copy (reordered) does not replace it
    out = _resilient_step(m, s, [True, False], [9, 0], [b, z], 11)
    np.testing.assert_array_equal(out, a)
    assert s.stamp[0, 0, 0] == 10
    # the same timestamp (a stale repeat or the second redundant copy) does not either
    out = _resilient_step(m, s, [True, False], [10, 0], [b, z], 12)
    np.testing.assert_array_equal(out, a)
    # a newer one does
    out = _resilient_step(m, s, [True, False], [12, 0], [c, z], 12)
    np.testing.assert_array_equal(out, c)
    # nothing arrives: the buffer is kept
    out = _resilient_step(m, s, [False, False], [0, 0], [z, z], 13)
    np.testing.assert_array_equal(out, c)
    assert s.has[0, 0].tolist() == [True, False]


def test_resilient_serial_numbers_wrap_at_2_16():
    m = ResilientComm(lam=0.3)
    s = m.init_state(1, 1, 2, 2)
    out = _resilient_step(m, s, [True, True], [65534, 65535], [[1, 0], [0, 1]], 65535)
    # tau = 1 and 0: the freshest counts fully, the other exp(-0.3)
    np.testing.assert_allclose(out, [np.exp(-0.3), 1.0], rtol=1e-6)
    # stamp 2 (after wrap) is newer than 65534: it replaces; stamp 65000 is older than 65535
    out = _resilient_step(m, s, [True, True], [2, 65000], [[0.5, 0], [1, 1]], 65540 % 65536)
    assert s.stamp[0, 0].tolist() == [2, 65535]
    # ages at step 4: tau = 2 (stamp 2) and 5 (stamp 65535)
    np.testing.assert_allclose(out, [0.5, np.exp(-0.3 * 3)], rtol=1e-6)
    # half a cycle apart is undefined in RFC 1982: neither replaces the other
    s2 = m.init_state(1, 1, 1, 1)
    _resilient_step(m, s2, [True], [100], [[0.25]], 100)
    _resilient_step(m, s2, [True], [100 + 32768], [[0.75]], 100)
    assert s2.stamp[0, 0, 0] == 100


def test_resilient_fusion_weights_softmax_over_max():
    lam = 0.3
    m = ResilientComm(lam=lam)
    s = m.init_state(1, 1, 3, 4)
    rng = np.random.default_rng(1)
    content = rng.random((3, 4)).astype(np.float32)
    stamps = [20, 18, 15]
    out = _resilient_step(m, s, [True, True, True], stamps, content, 20)
    tau = 20 - np.array(stamps)
    w = np.exp(-lam * tau) / np.exp(-lam * tau).sum()             # softmax(-lambda tau)
    want = ((w / w.max())[:, None] * content).max(axis=0)
    np.testing.assert_allclose(out, want, rtol=1e-6)
    # ages grow while nothing arrives; relative weights stay (all age by one)
    out2 = _resilient_step(m, s, [False] * 3, [0] * 3, np.zeros((3, 4)), 21)
    np.testing.assert_allclose(out2, want, rtol=1e-6)
    # lambda = 0: all weights equal
    m0 = ResilientComm(lam=0.0)
    s0 = m0.init_state(1, 1, 3, 4)
    out0 = _resilient_step(m0, s0, [True, True, True], stamps, content, 20)
    np.testing.assert_array_equal(out0, content.max(axis=0))
    # large lambda: only the freshest sender counts
    big = ResilientComm(lam=50.0)
    sb = big.init_state(1, 1, 3, 4)
    outb = _resilient_step(big, sb, [True, True, True], stamps, content, 20)
    np.testing.assert_allclose(outb, content[0], atol=1e-12)
    # the `lambda` spelling of the parameter
    assert make_method("resilient", **{"lambda": 0.5}).lam == 0.5


def test_resilient_max_age_forgets():
    m = ResilientComm(lam=0.0, max_age=3)
    s = m.init_state(1, 1, 2, 2)
    _resilient_step(m, s, [True, True], [10, 12], [[1, 0], [0, 1]], 12)
    out = _resilient_step(m, s, [False, False], [0, 0], [[0, 0], [0, 0]], 13)
    np.testing.assert_array_equal(out, [1, 1])        # ages 3 and 1: kept
    out = _resilient_step(m, s, [False, False], [0, 0], [[0, 0], [0, 0]], 14)
    np.testing.assert_array_equal(out, [0, 1])        # age 4 > 3: forgotten
    assert s.has[0, 0].tolist() == [False, True]
    out = _resilient_step(m, s, [False, False], [0, 0], [[0, 0], [0, 0]], 16)
    assert not out.any() and not s.has.any()
    # without max_age nothing is forgotten
    m2 = ResilientComm(lam=0.0)
    s2 = m2.init_state(1, 1, 1, 1)
    _resilient_step(m2, s2, [True], [0], [[1.0]], 0)
    assert _resilient_step(m2, s2, [False], [0], [[0.0]], 30000)[0] == 1.0


def test_resilient_parameter_validation():
    with pytest.raises(ValueError, match="redundancy 0 is out of range"):
        ResilientComm(redundancy=0)
    with pytest.raises(ValueError, match="lambda -1"):
        ResilientComm(lam=-1)
    with pytest.raises(ValueError, match="max_age"):
        ResilientComm(max_age=-2)
    with pytest.raises(ValueError, match="unknown ResilientComm parameter"):
        ResilientComm(gamma=3)
    assert ResilientComm(redundancy=1, max_age=5).params() == {
        "redundancy": 1, "lambda": 0.3, "max_age": 5}


def test_resilient_keeps_buffer_through_loss_in_an_episode():
    """Under heavy loss ResilientComm keeps directing NAV agents, Full-Comm cannot."""
    seeds = 42 + np.arange(30)
    s = [ChannelSettings(loss=0.6)] * 30
    task = make_task("nav")
    full = run_batch(task, FullComm(), s, seeds).scores["performance"].mean()
    res = run_batch(task, ResilientComm(), s, seeds).scores["performance"].mean()
    assert res > full + 10


# ------------------------------------------------------------------------------- load

@pytest.mark.parametrize("name,msgs,bits,wire", [
    ("full", 1, 12_800, F32_MSG),
    ("compressed", 1, 1_600, Q4_MSG),
    ("resilient", 2, 25_600, 2 * F32_MSG),
    ("no-comm", 0, 0, 0),
])
@pytest.mark.parametrize("task_name,links", [("nav", 4), ("cp", 12), ("search", 4)])
def test_load_per_step_matches_hand_computation(name, msgs, bits, wire, task_name, links):
    task = make_task(task_name)
    res = run_batch(task, make_method(name), [ChannelSettings()] * 2, [42, 43])
    np.testing.assert_array_equal(res.messages_per_step, links * msgs)
    np.testing.assert_array_equal(res.payload_bits_per_step, links * bits)
    np.testing.assert_array_equal(res.wire_bytes_per_step, links * wire)
    np.testing.assert_array_equal(res.sent_fraction, 1.0 if msgs else 0.0)


def test_load_is_counted_even_for_lost_copies():
    res = run_batch(make_task("nav"), FullComm(), [ChannelSettings(loss=0.8)] * 2, [42, 43])
    np.testing.assert_array_equal(res.messages_per_step, 4)


def test_load_under_bit_budget_resilient_sends_two_200_element_copies():
    task = make_task("nav")
    res = run_batch(task, ResilientComm(), [ChannelSettings(budget=1.0)] * 2, [42, 43])
    np.testing.assert_array_equal(res.messages_per_step, 8)
    np.testing.assert_array_equal(res.payload_bits_per_step, 8 * 200 * 32)
    np.testing.assert_array_equal(res.wire_bytes_per_step, 8 * wire_size(200, Encoding.F32))


def test_event_sent_fraction_is_the_fraction_of_unfinished_directives():
    task = make_task("nav")
    seeds = 42 + np.arange(10)
    traced = run_batch(task, FullComm(), [ChannelSettings()] * 10, seeds, trace=True)
    active = (traced.trace["goal"] >= 0)            # (E, T, N): agents not yet finished
    ev = run_batch(task, EventTriggered(), [ChannelSettings()] * 10, seeds)
    np.testing.assert_allclose(ev.sent_fraction, active.mean(axis=(1, 2)))
    np.testing.assert_allclose(ev.messages_per_step, active.sum(axis=(1, 2)) / task.n_steps)
    np.testing.assert_allclose(ev.payload_bits_per_step, ev.messages_per_step * 12_800)
    assert (ev.sent_fraction < 1).any() and (ev.sent_fraction > 0.5).all()
    # the same trajectories: a zero directive and no message both mean "no directive"
    np.testing.assert_array_equal(ev.scores["performance"], traced.scores["performance"])


def test_channel_counts_wire_bytes_of_truncated_copies_as_sent():
    # Load is what the sender puts on the wire, before the channel truncates it.
    ch = Channel([ChannelSettings(bandwidth=0.9)], [42], Topology.coordinator_to_agents(1), 2,
                 1, 400)
    out = CompressedComm().encode(np.ones((1, 1, 400), np.float32),
                                  EncodeContext(0, np.array([np.inf])))
    tx = ch.transmit(0, out)
    assert tx.kept[0, 0, 0] == 320
    assert ch.load.wire_bytes[0] == Q4_MSG and ch.load.payload_bits[0] == 1600


# ------------------------------------------------------------------------------- registry

def test_registry_names():
    assert set(METHODS) == {"no-comm", "full", "compressed", "event", "resilient", "adaptive"}
    for name, cls in METHODS.items():
        m = make_method(name)
        assert isinstance(m, cls) and isinstance(m, Method) and m.name == name


def test_user_method_by_spec(importable_tests):
    m = make_method("tests.fixtures.mymethod:HoldLast", every=3)
    assert isinstance(m, Method) and m.name == "hold-last" and m.params() == {"every": 3}
    res = run_batch(make_task("nav"), m, [ChannelSettings()] * 3, [42, 43, 44])
    # sends at steps 0, 3, ..., 48: 17 of 50 steps, 4-bit copies
    np.testing.assert_allclose(res.messages_per_step, 4 * 17 / 50)
    np.testing.assert_allclose(res.payload_bits_per_step, 4 * 17 * 1600 / 50)
    np.testing.assert_allclose(res.wire_bytes_per_step, 4 * 17 * Q4_MSG / 50)
    assert (res.scores["performance"] > 50).all()


@pytest.mark.parametrize("spec,match", [
    ("bar", r"unknown method 'bar'; choose one of no-comm, full.*package\.module:ClassName"),
    ("tests.fixtures.nosuchmodule:X", r"cannot import module 'tests\.fixtures\.nosuchmodule'"),
    ("tests.fixtures.mymethod:Missing", r"has no attribute 'Missing'"),
    ("tests.fixtures.mymethod:NotAMethod", r"not an agentcomm\.core\.Method subclass"),
    ("tests.fixtures.mymethod:make_default", r"not an agentcomm\.core\.Method subclass"),
])
def test_bad_method_specs_are_refused_clearly(importable_tests, spec, match):
    with pytest.raises(ValueError, match=match):
        make_method(spec)


def test_user_method_bad_params(importable_tests):
    with pytest.raises(ValueError, match="every 0"):
        make_method("tests.fixtures.mymethod:HoldLast", every=0)
    with pytest.raises(TypeError):
        make_method("full", threshold=3)


# ------------------------------------------------------------------------------- method checker

@pytest.mark.parametrize("name", sorted(METHODS))
def test_stock_methods_pass_the_method_checker(name):
    from agentcomm.checker import check_method

    assert "batch invariance" in check_method(name, "cp")
    check_method(name, "nav", seeds=(42, 43))


def test_user_method_passes_the_method_checker(importable_tests):
    from agentcomm.checker import check_method

    check_method("tests.fixtures.mymethod:HoldLast", "nav")


class _TooManyCopies(FullComm):
    def encode(self, vectors, ctx):
        out = ResilientComm().encode(vectors, ctx)
        return out


class _Noisy(FullComm):
    def encode(self, vectors, ctx):
        out = super().encode(vectors, ctx)
        sent = np.random.random(out.sent.shape) < 0.5
        return type(out)(out.content, sent, out.n, out.bits)


class _FlatDecode(FullComm):
    def decode(self, state, inbox, step):
        return super().decode(state, inbox, step)[:, 0]


class _Loud(FullComm):
    def encode(self, vectors, ctx):
        out = super().encode(vectors, ctx)
        return type(out)(out.content * 2, out.sent, out.n, out.bits)


class _EightBit(FullComm):
    def encode(self, vectors, ctx):
        out = super().encode(vectors, ctx)
        return type(out)(out.content, out.sent, out.n, out.bits // 4)


class _BatchDependent(FullComm):
    def decode(self, state, inbox, step):
        view = super().decode(state, inbox, step)
        return view * (1.0 if view.shape[0] == 1 else 0.4)


class _Leaky(FullComm):
    """Keeps state outside init_state: a second run differs from the first."""

    def __init__(self):
        self.seen = 0

    def decode(self, state, inbox, step):
        self.seen += 1
        view = super().decode(state, inbox, step)
        return view * (1.0 if self.seen < 60 else 0.0)


@pytest.mark.parametrize("method,task,match", [
    (_TooManyCopies(), "nav", r"\[encode\]: sent 2 copies per link but declares copies=1"),
    (_Noisy(), "nav", r"\[encode\]: encode is not pure"),
    (_FlatDecode(), "nav", r"\[decode\].*shape"),
    (_Loud(), "nav", r"\[encode\].*\[0, 1\]"),
    (_EightBit(), "nav", r"\[encode\]: Outgoing.bits must be 4 or 32"),
    (_BatchDependent(), "nav", r"\[batch invariance\]"),
    (_Leaky(), "nav", r"\[determinism\]"),
])
def test_method_checker_refuses_broken_methods(method, task, match):
    from agentcomm.checker import MethodCheckError, check_method

    with pytest.raises(MethodCheckError, match=match):
        check_method(method, task)
