"""Paired bootstrap confidence intervals of a mean difference, resampling whole sequences.

Frames of one sequence share a subject, an object and a motion, so their errors are correlated; a
bootstrap over frames would understate the uncertainty. The *cluster* (block) bootstrap resamples
sequences with replacement and recomputes the pooled mean difference over every frame of the drawn
sequences (Davison & Hinkley 1997, §3.8, strategy 1; percentile interval). The differences are paired:
the same frames are scored by both methods, so the per-frame difference removes what the frames have in
common.

Written here because neither scipy (``scipy.stats.bootstrap`` resamples observations, not groups) nor
another maintained library we may ship offers a seeded cluster bootstrap; it is a few vectorised lines.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import pandas as pd
from scipy.stats import norm

from chore_eval.common.rng import keyed_rng

#: Resamples per interval: the 2.5 % / 97.5 % percentiles are then stable to about 1 % of the width.
DEFAULT_RESAMPLES = 10_000
#: Power of :func:`sequences_to_resolve`: the chance that a run of that many sequences resolves the sign.
RESOLVE_POWER = 0.8
#: Columns that identify one scored view in a ``frames.csv``.
FRAME_KEY = ("sequence", "frame", "kinect")


@dataclass(frozen=True)
class Interval:
    """A mean difference and its bootstrap interval (NaN bounds when fewer than two sequences)."""

    estimate: float
    low: float
    high: float
    frames: int
    sequences: int
    level: float = 0.95

    @property
    def resolved(self) -> bool:
        """True when the interval excludes zero (the sign of the difference is supported by the data)."""
        return bool(np.isfinite(self.low) and np.isfinite(self.high) and (self.low > 0 or self.high < 0))

    def to_dict(self, prefix: str = "") -> dict[str, float | int]:
        return {f"{prefix}estimate": self.estimate, f"{prefix}low": self.low, f"{prefix}high": self.high,
                f"{prefix}frames": self.frames, f"{prefix}sequences": self.sequences}


def sequences_to_resolve(interval: Interval, power: float = RESOLVE_POWER) -> int | None:
    """Sequences a paired comparison needs for its interval to exclude zero with probability ``power``,
    if the true difference is ``interval.estimate`` and the spread per sequence is what this interval
    shows (the power rule of ``docs/ablation.md``).

    The interval's half-width h shrinks as 1/√sequences, so with n sequences now the need is
    ``n · ((z + z_power) · h / (z · |estimate|))²``, rounded up, z the two-sided normal quantile of the
    interval's level (1.96) and z_power that of ``power`` (0.84). None when the interval already excludes
    zero, has no bounds (fewer than two sequences) or the estimate is zero (no number of sequences gives
    a sign).
    """
    if interval.resolved or not (np.isfinite(interval.low) and np.isfinite(interval.high)):
        return None
    if interval.estimate == 0 or not np.isfinite(interval.estimate):
        return None
    z = float(norm.ppf(0.5 + interval.level / 2.0))
    half_width = (interval.high - interval.low) / 2.0
    factor = (z + float(norm.ppf(power))) * half_width / (z * abs(interval.estimate))
    return max(interval.sequences + 1, math.ceil(interval.sequences * factor**2))


def cluster_bootstrap_mean(values: np.ndarray, groups: np.ndarray, rng: np.random.Generator,
                           resamples: int = DEFAULT_RESAMPLES, level: float = 0.95) -> Interval:
    """Pooled mean of ``values`` (N,) and its percentile interval, resampling the labels of ``groups`` (N,).

    Each resample draws G groups with replacement (G = number of distinct labels) and takes the mean over
    all values of the drawn groups. With fewer than two groups there is nothing to resample: the bounds
    are NaN. NaN values must be removed by the caller (ValueError otherwise).
    """
    values = np.asarray(values, dtype=np.float64).reshape(-1)
    groups = np.asarray(groups).reshape(-1)
    if len(values) != len(groups):
        raise ValueError(f"{len(values)} values but {len(groups)} group labels")
    if not np.isfinite(values).all():
        raise ValueError("values must be finite (drop frames that were not scored first)")
    if not 0 < level < 1:
        raise ValueError(f"level must be in (0, 1), got {level}")
    if len(values) == 0:
        return Interval(np.nan, np.nan, np.nan, 0, 0, level)
    _, index = np.unique(groups, return_inverse=True)
    # Sums of deviations from the first value: exact zeros for a constant difference (zero-width
    # interval without rounding noise), and better conditioned than raw sums in general.
    shift = float(values[0])
    sums = np.bincount(index, weights=values - shift)
    sizes = np.bincount(index).astype(np.float64)
    estimate = shift + float(sums.sum() / sizes.sum())
    count = len(sums)
    if count < 2:
        return Interval(estimate, np.nan, np.nan, len(values), count, level)
    draws = rng.integers(0, count, size=(resamples, count))
    means = shift + sums[draws].sum(axis=1) / sizes[draws].sum(axis=1)
    alpha = (1.0 - level) / 2.0
    low, high = (float(q) for q in np.quantile(means, [alpha, 1.0 - alpha]))
    return Interval(estimate, low, high, len(values), count, level)


def paired_differences(frames: pd.DataFrame, reference: pd.DataFrame, metric: str) -> pd.DataFrame:
    """Per view scored by both tables with a finite ``metric``: sequence, frame, kinect, value, reference,
    difference (value − reference), in the tables' units (SI in ``frames.csv``)."""
    def finite(df: pd.DataFrame) -> pd.DataFrame:
        rows = df[(df["status"] == "scored")]
        rows = rows[np.isfinite(rows[metric].astype(float))]
        out = rows[list(FRAME_KEY)].astype({"sequence": str, "frame": str, "kinect": int})
        out[metric] = rows[metric].astype(float).to_numpy()
        return out

    joined = finite(frames).merge(finite(reference), on=list(FRAME_KEY), suffixes=("", "_reference"),
                                  validate="one_to_one")
    joined = joined.rename(columns={metric: "value", f"{metric}_reference": "reference"})
    joined["difference"] = joined["value"] - joined["reference"]
    return joined.sort_values(list(FRAME_KEY), ignore_index=True)


def paired_bootstrap(frames: pd.DataFrame, reference: pd.DataFrame, metric: str, seed: int, key: str,
                     scale: float = 1.0, resamples: int = DEFAULT_RESAMPLES, level: float = 0.95) -> Interval:
    """Mean of ``metric`` in ``frames`` minus ``reference`` over the views both scored, times ``scale``
    (e.g. 100 for cm), with its sequence-resampled interval. ``key`` names the comparison, so each
    comparison has its own random stream derived from ``seed``."""
    pairs = paired_differences(frames, reference, metric)
    return cluster_bootstrap_mean(pairs["difference"].to_numpy() * scale, pairs["sequence"].to_numpy(),
                                  keyed_rng(seed, key), resamples=resamples, level=level)
