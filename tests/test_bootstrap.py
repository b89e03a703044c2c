"""The paired, sequence-resampled bootstrap against closed-form cases."""

import numpy as np
import pandas as pd
import pytest

from chore_eval.common.rng import keyed_rng
from chore_eval.evaluation.bootstrap import (
    Interval,
    cluster_bootstrap_mean,
    paired_bootstrap,
    paired_differences,
    sequences_to_resolve,
)


def _frames(values, sequences, status=None):
    n = len(values)
    return pd.DataFrame({"sequence": sequences, "frame": [f"t{i:04d}.000" for i in range(n)],
                         "kinect": [1] * n, "status": status or ["scored"] * n,
                         "chamfer_object": values})


def test_constant_difference_has_zero_width_interval():
    rng = np.random.default_rng(0)
    sequences = np.repeat([f"s{i}" for i in range(10)], 4)
    # Dyadic values: the per-frame differences are exactly 1/32, so the interval is exactly one point.
    reference = rng.integers(0, 512, size=40) / 1024.0
    a, ref = _frames(reference + 1 / 32, sequences), _frames(reference, sequences)
    interval = paired_bootstrap(a, ref, "chamfer_object", seed=3, key="a-g", scale=100.0)
    assert interval.low == interval.high == interval.estimate == 100 / 32
    assert interval.frames == 40 and interval.sequences == 10
    assert interval.resolved
    # Any constant: the width is rounding only.
    reference = rng.gamma(2.0, 0.05, size=40)
    interval = paired_bootstrap(_frames(reference + 0.031, sequences), _frames(reference, sequences),
                                "chamfer_object", seed=3, key="a-g", scale=100.0)
    assert interval.estimate == pytest.approx(3.1, abs=1e-12)
    assert interval.high - interval.low < 1e-12


def test_interval_covers_the_true_mean_at_the_nominal_rate():
    # 30 sequences of 4 frames: a sequence effect (sd 1) plus frame noise (sd 0.5) around a true mean of
    # 0.7. Percentile cluster bootstraps undercover slightly at this size (92.4 % over 1 000 trials); the
    # band allows for that and for the Monte-Carlo error of 400 trials (sd 1.3 %), yet fails for an
    # interval that ignores the clustering (resampling frames: 69 %) or one twice too wide (99.9 %).
    true_mean, trials, hits = 0.7, 400, 0
    groups = np.repeat(np.arange(30), 4)
    for trial in range(trials):
        rng = np.random.default_rng([11, trial])
        values = true_mean + rng.normal(0, 1.0, 30)[groups] + rng.normal(0, 0.5, len(groups))
        interval = cluster_bootstrap_mean(values, groups, keyed_rng(trial, "coverage"), resamples=2000)
        hits += interval.low <= true_mean <= interval.high
    assert 0.90 <= hits / trials <= 0.985


def test_same_seed_same_interval_and_keys_give_separate_streams():
    rng = np.random.default_rng(1)
    values, groups = rng.normal(size=60), np.repeat(np.arange(12), 5)
    first = cluster_bootstrap_mean(values, groups, keyed_rng(0, "b-g"))
    assert first == cluster_bootstrap_mean(values, groups, keyed_rng(0, "b-g"))
    assert first != cluster_bootstrap_mean(values, groups, keyed_rng(0, "c-g"))
    assert first.low < first.estimate < first.high


def test_resampling_is_by_sequence_not_by_frame():
    # Two sequences, each constant: a frame bootstrap would give a narrow interval around the mean; the
    # sequence bootstrap can only draw (a, a), (a, b), (b, b), so its bounds are the two sequence means.
    values = np.array([1.0] * 50 + [3.0] * 50)
    groups = np.array(["x"] * 50 + ["y"] * 50)
    interval = cluster_bootstrap_mean(values, groups, keyed_rng(0, "k"), resamples=4000)
    assert interval.estimate == pytest.approx(2.0)
    assert interval.low == pytest.approx(1.0) and interval.high == pytest.approx(3.0)


def test_one_sequence_has_no_interval():
    interval = cluster_bootstrap_mean(np.array([1.0, 2.0]), np.array(["s", "s"]), keyed_rng(0, "k"))
    assert interval.estimate == pytest.approx(1.5) and np.isnan(interval.low) and np.isnan(interval.high)
    assert not interval.resolved


def test_pairs_only_views_both_scored():
    a = _frames([0.1, 0.2, np.nan, 0.4], ["s0", "s0", "s1", "s1"], ["scored", "scored", "scored", "missing"])
    g = _frames([0.05, 0.1, 0.3, 0.3], ["s0", "s0", "s1", "s1"], ["scored", "failed", "scored", "scored"])
    pairs = paired_differences(a, g, "chamfer_object")
    assert list(pairs["frame"]) == ["t0000.000"]
    assert pairs["difference"].iloc[0] == pytest.approx(0.05)


def test_non_finite_values_are_refused():
    with pytest.raises(ValueError, match="finite"):
        cluster_bootstrap_mean(np.array([1.0, np.nan]), np.array([0, 1]), keyed_rng(0, "k"))


def test_sequences_to_resolve_follows_the_square_root_rule():
    # half-width 2 at estimate 1 over 10 sequences: 10 · (2.8016 · 2 / 1.96)² = 81.7 → 82
    assert sequences_to_resolve(Interval(1.0, -1.0, 3.0, 40, 10)) == 82
    # the same spread with a larger effect needs fewer, never fewer than one more than now
    assert sequences_to_resolve(Interval(1.9, -0.1, 3.9, 40, 10)) == 23
    assert sequences_to_resolve(Interval(1.99, -0.01, 3.99, 40, 10)) == 21
    assert sequences_to_resolve(Interval(2.0, -1e-9, 4.0, 40, 100)) == 205
    assert sequences_to_resolve(Interval(1.0, 0.5, 1.5, 40, 10)) is None  # resolved already
    assert sequences_to_resolve(Interval(0.0, -1.0, 1.0, 40, 10)) is None  # no sign to resolve
    assert sequences_to_resolve(Interval(1.0, np.nan, np.nan, 4, 1)) is None
    # more power needs more sequences
    assert sequences_to_resolve(Interval(1.0, -1.0, 3.0, 40, 10), power=0.9) > 82


def test_drawn_intervals_shrink_to_resolve_near_the_predicted_size():
    # a difference of mean 0.3, spread 1 per sequence: 12 sequences rarely resolve it; the rule's n does
    # about 80 % of the time
    rng = np.random.default_rng(5)
    first = cluster_bootstrap_mean(rng.normal(0.3, 1.0, 12), np.arange(12), rng, resamples=2000)
    needed = sequences_to_resolve(first) or 12
    resolved = [cluster_bootstrap_mean(rng.normal(0.3, 1.0, needed), np.arange(needed), rng,
                                       resamples=500).resolved for _ in range(100)]
    assert needed > 12
    assert 0.45 < np.mean(resolved) <= 1.0
