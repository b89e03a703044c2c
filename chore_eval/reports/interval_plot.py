"""Figure of paired differences to a reference with their 95 % intervals, beside the paper's differences.

One panel per metric; one line per entry (top to bottom in table order): the interval as a bar, the
estimate as a dot, the paper's difference (when it has one) as a cross, and zero as a vertical line,
so "the interval excludes zero on the paper's side" can be read off directly. PNG without a timestamp.
"""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import pandas as pd  # noqa: E402

from chore_eval.reports.comparison import Metric  # noqa: E402
from chore_eval.reports.plots import _save  # noqa: E402


def plot_differences(frame: pd.DataFrame, metrics: list[Metric], reference: str, reference_label: str,
                     unit: str, path: str | Path) -> Path:
    """Differences of every non-reference entry of ``frame`` (:func:`comparison.comparison_frame`)."""
    rows = frame[frame["name"] != reference].reset_index(drop=True)
    paper_ref = frame.loc[frame["name"] == reference]
    label_inches = 0.075 * max((len(str(label)) for label in rows["label"]), default=4) + 0.2
    width = 3.6 * len(metrics) + label_inches
    fig, axes = plt.subplots(1, len(metrics), figsize=(width, 0.45 * len(rows) + 1.6), squeeze=False)
    fig.subplots_adjust(left=label_inches / width, right=0.98, bottom=0.2, top=0.86, wspace=0.15)
    y = np.arange(len(rows))[::-1]
    for ax, m in zip(axes[0], metrics, strict=True):
        estimate = rows[f"{m.short}_diff"].to_numpy(float)
        low, high = rows[f"{m.short}_diff_low"].to_numpy(float), rows[f"{m.short}_diff_high"].to_numpy(float)
        has = np.isfinite(low) & np.isfinite(high)
        ax.hlines(y[has], low[has], high[has], color="tab:blue", lw=2.5, label="here, 95 % CI")
        ax.plot(estimate, y, "o", color="tab:blue", ms=5)
        if len(paper_ref):
            paper = rows[f"{m.short}_paper"].to_numpy(float) - float(paper_ref[f"{m.short}_paper"].iloc[0])
            if np.isfinite(paper).any():
                ax.plot(paper, y, "x", color="tab:red", ms=7, mew=2, label="paper")
        ax.axvline(0.0, color="0.3", lw=1)
        for yi in y[~np.isfinite(estimate)]:
            ax.text(0.02, yi, "not run", transform=ax.get_yaxis_transform(), va="center", fontsize=8,
                    color="0.4")
        ax.set_yticks(y, rows["label"].tolist() if m is metrics[0] else [""] * len(rows))
        ax.set_xlabel(f"{m.label} − {reference_label} ({unit})")
        ax.set_title(f"{m.label}: difference to {reference_label}", fontsize=10)
        ax.grid(axis="x", alpha=0.3)
    handles, labels = axes[0][0].get_legend_handles_labels()
    if handles:
        fig.legend(handles, labels, loc="upper center", ncol=2, fontsize=8, frameon=False)
    return _save(fig, Path(path))
