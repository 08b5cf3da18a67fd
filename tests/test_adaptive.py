"""AdaptiveComm (issue 14): its sender's choices, its receiver's estimates, the method contract."""

from __future__ import annotations

import numpy as np
import pytest

from agentcomm.bench.runner import run_batch
from agentcomm.checker import check_method
from agentcomm.core import EncodeContext, Inbox
from agentcomm.methods import make_method
from agentcomm.methods.adaptive import AdaptiveComm
from agentcomm.settings import ChannelSettings
from agentcomm.tasks import make_task
from agentcomm.wire import quantize4

D = 400


def _encode(vec: np.ndarray, budget: float = np.inf, **params):
    m = AdaptiveComm(**params)
    return m.encode(vec[None, None].astype(np.float32),
                    EncodeContext(step=0, budget_bits=np.array([budget])))


@pytest.mark.parametrize("task", ["cp", "nav"])
def test_passes_check_method(task):
    assert "batch invariance" in check_method("adaptive", task)


def test_sender_chooses_compression_fidelity_and_redundancy():
    one_hot = np.zeros(D)
    one_hot[17] = 1.0
    out = _encode(one_hot)  # exact at 4 bits: compressed, 8 copies in one full payload's bits
    assert out.sent.sum() == 8 and (out.bits[out.sent] == 4).all() and (out.n == D).all()
    graded = np.full(D, 0.3)  # 4 bits would distort it: fidelity, one 32-bit copy
    out = _encode(graded)
    assert out.sent.sum() == 1 and out.bits[0, 0, 0] == 32
    assert np.array_equal(out.content[0, 0], graded.astype(np.float32))
    out = _encode(graded, budget=6400)  # a 32-bit copy does not fit: compress, 4 copies
    assert out.sent.sum() == 4 and (out.bits[out.sent] == 4).all()
    assert np.array_equal(out.content[0, 0], quantize4(graded.astype(np.float32)))
    out = _encode(one_hot, budget=800)  # not even one 4-bit copy: its largest prefix
    assert out.sent.sum() == 1 and out.n[0, 0, 0] == 200
    assert _encode(one_hot, budget=25_600, spend_bits=25_600).sent.sum() == 8  # capped


def _inbox(present, stamp, content):
    p = np.array(present, bool).reshape(1, 1, -1)
    k = p.shape[-1]
    return Inbox(present=p, stamp=np.array(stamp).reshape(1, 1, k),
                 stale=np.zeros_like(p), n=np.full((1, 1, k), D),
                 content=np.asarray(content, np.float32).reshape(1, 1, k, D))


def test_receiver_estimates_gaps_and_churn_and_discounts_age_accordingly():
    m = AdaptiveComm()
    st = m.init_state(1, 1, 2, D)
    a, b = np.zeros(D), np.zeros(D)
    a[:10], b[100:110] = 1.0, 1.0
    # sender 0 delivers every 4th step (a lossy link), sender 1 every step; contents static
    for t in range(100):
        view = m.decode(st, _inbox([t % 4 == 0, True], [t, t], [a, b]), t)
    assert st.gap[0, 0, 0] == pytest.approx(4.0, abs=0.2)
    assert st.gap[0, 0, 1] == pytest.approx(1.0)
    assert st.churn.max() == 0.0
    # static content: age costs nothing, sender 0's 3-step-old grid counts fully
    assert view[0, 0, :10].min() == 1.0 and view[0, 0, 100:110].min() == 1.0
    # content that changes every delivery is discounted by age (in units of its gap)
    st = m.init_state(1, 1, 2, D)
    for t in range(100):
        c = np.roll(a, 10 * t)
        view = m.decode(st, _inbox([t % 4 == 0, True], [t, t], [c, b]), t)
    assert st.churn[0, 0, 0] > 0.9
    assert view[0, 0][np.roll(a, 10 * 96) > 0].max() == pytest.approx(np.exp(-0.3 * 3 / 4),
                                                                      rel=0.05)


def test_beats_full_and_matches_resilient_under_heavy_loss_in_nav():
    task, seeds = make_task("nav"), np.arange(42, 52)
    ch = [ChannelSettings(loss=0.8)] * len(seeds)
    perf = {m: run_batch(task, make_method(m), ch, seeds).scores["performance"].mean()
            for m in ("full", "resilient", "adaptive")}
    assert perf["adaptive"] > perf["full"] + 30 and perf["adaptive"] >= perf["resilient"]


def test_not_part_of_method_all():
    from agentcomm.bench.conditions import ALL_METHODS, EXTRA_METHODS, expand

    assert "adaptive" not in expand(["all"], ALL_METHODS, "method")
    assert expand(["adaptive"], ALL_METHODS, "method", extra=EXTRA_METHODS) == ("adaptive",)
