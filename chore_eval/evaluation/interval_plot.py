"""Figure of paired differences to a reference with their 95 % intervals, beside the paper's differences.

One panel per metric; one line per entry (top to bottom in table order): the interval as a bar, the
estimate as a dot, the paper's difference (when it has one) as a cross, and zero as a vertical line,
so "the interval excludes zero on the paper's side" can be read off directly. Each entry's bar and dot
are in its method's colour (:func:`chore_eval.render.colors.method_colors` of the labels, as in every
plot of a report); the paper's crosses are black. PNG without a timestamp.
"""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import pandas as pd  # noqa: E402

from chore_eval.evaluation.comparison import Metric  # noqa: E402
from chore_eval.evaluation.plots import _save  # noqa: E402
from chore_eval.render.colors import RGB, method_colors  # noqa: E402


def plot_differences(frame: pd.DataFrame, metrics: list[Metric], reference: str, reference_label: str,
                     unit: str, path: str | Path, colors: dict[str, RGB] | None = None) -> Path:
    """Differences of every non-reference entry of ``frame`` (:func:`comparison.comparison_frame`);
    ``colors`` {label: RGB} (default :func:`method_colors` of the frame's labels in order)."""
    rows = frame[frame["name"] != reference].reset_index(drop=True)
    paper_ref = frame.loc[frame["name"] == reference]
    label_inches = 0.075 * max((len(str(label)) for label in rows["label"]), default=4) + 0.2
    width = 3.6 * len(metrics) + label_inches
    fig, axes = plt.subplots(1, len(metrics), figsize=(width, 0.45 * len(rows) + 1.6), squeeze=False)
    fig.subplots_adjust(left=label_inches / width, right=0.98, bottom=0.2, top=0.86, wspace=0.15)
    y = np.arange(len(rows))[::-1]
    palette = colors or method_colors(frame["label"].astype(str))
    row_colors = np.array([palette[str(label)] for label in rows["label"]]).reshape(-1, 3)
    for ax, m in zip(axes[0], metrics, strict=True):
        estimate = rows[f"{m.short}_diff"].to_numpy(float)
        low, high = rows[f"{m.short}_diff_low"].to_numpy(float), rows[f"{m.short}_diff_high"].to_numpy(float)
        has = np.isfinite(low) & np.isfinite(high)
        if has.any():  # an empty collection has no colour for the legend to show
            ax.hlines(y[has], low[has], high[has], colors=row_colors[has], lw=2.5, label="here, 95 % CI")
        ax.scatter(estimate, y, c=row_colors, s=25, zorder=3)
        if len(paper_ref):
            paper = rows[f"{m.short}_paper"].to_numpy(float) - float(paper_ref[f"{m.short}_paper"].iloc[0])
            if np.isfinite(paper).any():
                ax.plot(paper, y, "x", color="black", ms=7, mew=2, label="paper")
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
