"""Statistical ranks: paired t-tests over shared seeds, Holm-corrected; rank stability with the
same rule; the paired CI of NPD."""

from __future__ import annotations

import math

import numpy as np
import pytest

from agentcomm.metrics import (
    npd_ci,
    paired_p_value,
    ranks,
    stat_rank_stability,
    stat_ranks,
    t_quantile,
)

SEEDS = range(30)


def by_seed(values) -> dict[int, float]:
    return {s: float(v) for s, v in zip(SEEDS, values, strict=False)}


def test_paired_p_value_matches_the_t_distribution():
    d = [1.0, 2.0, 3.0, 4.0]
    a = {i: 10.0 + x for i, x in enumerate(d)}
    b = {i: 10.0 for i in range(4)}
    p = paired_p_value(a, b)
    t = np.mean(d) / (np.std(d, ddof=1) / 2.0)          # 3.873 on 3 degrees of freedom
    assert t_quantile(1.0 - p / 2.0, 3) == pytest.approx(t, rel=1e-9)
    assert paired_p_value(a, a) == 1.0                     # identical: inseparable
    shifted = {k: v + 0.5 for k, v in b.items()}
    assert paired_p_value(shifted, b) == 0.0               # the same gap on every seed


def test_pairing_separates_what_unpaired_noise_hides():
    rng = np.random.default_rng(3)
    scene = rng.normal(50, 10, 30)                         # per-seed difficulty, shared
    a = by_seed(scene + 1.0 + rng.normal(0, 0.3, 30))
    b = by_seed(scene)
    assert paired_p_value(a, b) < 1e-6
    # without shared seeds the scene variance swamps the 1-point gap (Welch fallback)
    b_other = {s + 100: v for s, v in b.items()}
    assert paired_p_value(a, b_other) > 0.05


def test_noise_does_not_change_ranks():
    rng = np.random.default_rng(7)
    base = rng.normal(96, 0.8, 30)
    samples = {m: by_seed(base + rng.normal(0, 0.5, 30)) for m in ("a", "b", "c", "d")}
    samples["e"] = by_seed(base - 10.0 + rng.normal(0, 0.5, 30))
    r = stat_ranks(samples)
    assert r == {"a": 1.0, "b": 1.0, "c": 1.0, "d": 1.0, "e": 5.0}
    means = {m: np.mean(list(v.values())) for m, v in samples.items()}
    assert len(set(ranks(means).values())) > 2          # exact-float ranks would differ


def test_rank_is_one_plus_the_methods_significantly_better():
    rng = np.random.default_rng(11)
    base = rng.normal(50, 5, 30)
    noise = lambda: rng.normal(0, 1.0, 30)  # noqa: E731
    # a > c clearly, b in between and inseparable from both
    samples = {"a": by_seed(base + 2.0 + noise()), "b": by_seed(base + 1.0 + noise() * 4),
               "c": by_seed(base + noise())}
    r = stat_ranks(samples)
    assert r["a"] == 1.0 and r["b"] == 1.0 and r["c"] == 2.0
    assert list(r) == ["a", "b", "c"]


def test_holm_correction_is_family_wise():
    # One pair at p ~ 0.03 separates alone but not among many pairs.
    d = [1.0, 2.0, 3.0, 4.0]
    a = {i: 10.0 + x for i, x in enumerate(d)}
    b = {i: 10.0 for i in range(4)}
    assert stat_ranks({"a": a, "b": b}) == {"a": 1.0, "b": 2.0}
    # two more methods too noisy to separate from anything: 6 pairs, Holm's first threshold
    # 0.05 / 6 < 0.03, so a and b now share a rank
    many = {"a": a, "b": b, "c": {0: -40.0, 1: 60.0, 2: 70.0, 3: -30.0},
            "d": {0: 70.0, 1: -40.0, 2: -30.0, 3: 60.0}}
    assert stat_ranks(many) == {"a": 1.0, "b": 1.0, "c": 1.0, "d": 1.0}


def test_identical_methods_do_not_dilute_the_correction():
    d = [1.0, 2.0, 3.0, 4.0, 5.0]
    a = {i: 10.0 + x for i, x in enumerate(d)}
    b = {i: 10.0 for i in range(5)}
    p = paired_p_value(a, b)
    assert 0.05 / 6 < p < 0.05 / 3
    # 3 tested pairs (a vs each copy of b) and 3 decided without a test (the copies are
    # identical): Holm over 3 pairs rejects; counting all 6 pairs would not
    copies = {"a": a, "b": b, "b2": dict(b), "b3": dict(b)}
    assert stat_ranks(copies) == {"a": 1.0, "b": 2.0, "b2": 2.0, "b3": 2.0}


def test_stat_ranks_validates():
    with pytest.raises(ValueError, match="no scores"):
        stat_ranks({"a": {}, "b": {0: 1.0}})
    with pytest.raises(ValueError, match="alpha"):
        stat_ranks({"a": {0: 1.0}}, alpha=1.5)


def test_stat_rank_stability_counts_only_real_changes():
    rng = np.random.default_rng(5)
    base = rng.normal(80, 5, 30)
    levels = 4
    a = [by_seed(base - 0.01 * k + rng.normal(0, 0.5, 30)) for k in range(levels)]
    b = [by_seed(base + 0.01 * k + rng.normal(0, 0.5, 30)) for k in range(levels)]
    c = [by_seed(base - 20.0 * k + rng.normal(0, 0.5, 30)) for k in range(levels)]
    rs = stat_rank_stability({"a": a, "b": b, "c": c}, severities=[0, 1, 2, 3])
    assert rs.ranks[0] == (1.0, 1.0, 1.0)               # clean: nothing separates them
    assert rs.ranks[-1] == (1.0, 1.0, 3.0)
    assert rs.rank_changes == 1                          # only c, between level 0 and 1
    assert rs.severities == (0.0, 1.0, 2.0, 3.0)
    assert math.isnan(rs.tau_clean_vs_max)               # all tied at clean: undefined
    with pytest.raises(ValueError, match="2 methods"):
        stat_rank_stability({"a": a})


def test_npd_ci_by_hand():
    d = np.array([1.0, 3.0, 2.0, 6.0, 3.0])
    p0 = {i: 100.0 for i in range(5)}
    p = {i: 100.0 - x for i, x in enumerate(d)}
    v, half = npd_ci(p0, p)
    assert v == pytest.approx(d.mean())
    assert half == pytest.approx(t_quantile(0.975, 4) * d.std(ddof=1) / math.sqrt(5))
    assert all(math.isnan(x) for x in npd_ci({0: 0.0, 1: 0.0}, {0: 0.0, 1: 0.0}))
    assert npd_ci(p0, p0) == (0.0, 0.0)
