"""The training log (CSV, one row per step and split) and its learning-curve PNG."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import pandas as pd

from chore_eval.common.atomic import atomic_path, write_text_atomic
from chore_eval.model.training_losses import LOSS_TERMS


class TrainingLog:
    """Rows of dicts with at least ``step`` and ``split``; rewritten atomically to ``path``."""

    def __init__(self, path: str | Path):
        self.path = Path(path)
        self.rows: list[dict[str, Any]] = []

    def resume(self, up_to_step: int) -> None:
        """Reload an existing log and drop rows after ``up_to_step`` (written by a run killed later)."""
        if self.path.exists():
            table = pd.read_csv(self.path)
            self.rows = table[table["step"] <= up_to_step].to_dict("records")

    def add(self, row: dict[str, Any]) -> None:
        self.rows.append(row)

    def frame(self) -> pd.DataFrame:
        return pd.DataFrame(self.rows)

    def write(self) -> None:
        write_text_atomic(self.path, self.frame().to_csv(index=False))


def plot_learning_curve(table: pd.DataFrame, path: str | Path, title: str = "") -> None:
    """Total loss (train, smoothed, and validation) and each loss term against step, log scale."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(11, 4))
    train = table[table["split"] == "train"]
    val = table[table["split"] == "val"]
    if len(train):
        window = max(1, len(train) // 50)
        axes[0].plot(train["step"], train["loss"], alpha=0.25, color="C0")
        axes[0].plot(
            train["step"], train["loss"].rolling(window, min_periods=1).mean(), color="C0", label="train"
        )
        for i, term in enumerate(LOSS_TERMS):
            if term in train:
                axes[1].plot(
                    train["step"],
                    train[term].rolling(window, min_periods=1).mean(),
                    color=f"C{i}",
                    label=term,
                )
    if len(val):
        axes[0].plot(val["step"], val["loss"], "o-", color="C3", label="validation")
    for ax, name in zip(axes, ("total loss", "train loss terms (weighted, smoothed)"), strict=True):
        ax.set_xlabel("step")
        ax.set_yscale("log")
        ax.set_title(name)
        ax.grid(alpha=0.3)
        if ax.lines:
            ax.legend(fontsize=8)
    if title:
        fig.suptitle(title)
    fig.subplots_adjust(left=0.07, right=0.98, bottom=0.12, top=0.86, wspace=0.22)
    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=100, format="png")
    plt.close(fig)
