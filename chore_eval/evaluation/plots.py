"""Report plots (matplotlib, Agg backend, PNG): error CDF per method and per-category bars.

Each function takes {method name: per-frame DataFrame} and writes one PNG atomically. PNG metadata
carries no timestamp, so the same data gives the same bytes. Each method keeps one colour in every panel
(and in the report's pictures): :func:`chore_eval.render.colors.method_colors`.
"""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import pandas as pd  # noqa: E402

from chore_eval.common.atomic import atomic_path  # noqa: E402
from chore_eval.metrics import Protocol  # noqa: E402
from chore_eval.render.colors import RGB, method_colors  # noqa: E402

PANELS = (("chamfer_human", "SMPL"), ("chamfer_object", "Object"))


def _save(fig, path: Path) -> Path:
    with atomic_path(path) as tmp:
        fig.savefig(tmp, format="png", dpi=110, metadata={"Software": None})
    plt.close(fig)
    return path


def _scored(df: pd.DataFrame, metric: str, scale: float) -> np.ndarray:
    values = df.loc[df["status"] == "scored", metric].astype(float).dropna().to_numpy()
    return np.sort(values * scale)


def plot_error_cdf(methods: dict[str, pd.DataFrame], protocol: Protocol, path: str | Path,
                   colors: dict[str, RGB] | None = None) -> Path:
    """Cumulative fraction of frames below each Chamfer error (``protocol``'s display unit), SMPL and
    object panels, one line per method (``colors``: {method: RGB}, default :func:`method_colors` of the
    methods in order)."""
    scale, unit = protocol.unit_scale, protocol.unit
    colors = colors or method_colors(methods)
    fig, axes = plt.subplots(1, 2, figsize=(9, 3.6))
    fig.subplots_adjust(left=0.08, right=0.98, bottom=0.15, top=0.9, wspace=0.25)
    for ax, (metric, title) in zip(axes, PANELS, strict=True):
        drawn = False
        for name, df in methods.items():
            values = _scored(df, metric, scale)
            if len(values):
                ax.step(values, np.arange(1, len(values) + 1) / len(values), where="post", label=name,
                        color=colors[name])
                drawn = True
        ax.set_title(f"{title} Chamfer distance")
        ax.set_xlabel(f"error ({unit})")
        ax.set_ylabel("fraction of frames")
        ax.set_ylim(0, 1.02)
        ax.grid(alpha=0.3)
        if drawn:
            ax.legend(fontsize=8)
        else:
            ax.text(0.5, 0.5, f"no {title.lower()} predictions", ha="center", va="center",
                    transform=ax.transAxes)
    return _save(fig, Path(path))


def plot_category_bars(methods: dict[str, pd.DataFrame], protocol: Protocol, path: str | Path,
                       colors: dict[str, RGB] | None = None) -> Path:
    """Mean (bar) and std (whisker) Chamfer error per object category (``protocol``'s display unit),
    grouped by method, SMPL and object panels (``colors`` as in :func:`plot_error_cdf`)."""
    scale, unit = protocol.unit_scale, protocol.unit
    colors = colors or method_colors(methods)
    categories = sorted({str(c) for df in methods.values()
                         for c in df.loc[df["status"] == "scored", "category"].dropna()})
    fig, axes = plt.subplots(2, 1, figsize=(max(6.0, 0.6 * len(categories) * max(1, len(methods))), 6.5))
    fig.subplots_adjust(left=0.12, right=0.98, bottom=0.13, top=0.97, hspace=0.45)
    width = 0.8 / max(1, len(methods))
    x = np.arange(len(categories))
    for ax, (metric, title) in zip(axes, PANELS, strict=True):
        if not any(_scored(df, metric, scale).size for df in methods.values()):
            ax.text(0.5, 0.5, f"no {title.lower()} predictions (human only)", ha="center", va="center",
                    transform=ax.transAxes)
            ax.set_xticks([])
            ax.set_yticks([])
            continue
        for i, (name, df) in enumerate(methods.items()):
            scored = df[df["status"] == "scored"]
            groups = [scored.loc[scored["category"] == c, metric].astype(float).dropna() * scale
                      for c in categories]
            means = [g.mean() if len(g) else 0.0 for g in groups]
            stds = [g.std(ddof=0) if len(g) else 0.0 for g in groups]
            ax.bar(x + (i - (len(methods) - 1) / 2) * width, means, width, yerr=stds, capsize=2, label=name,
                   color=colors[name])
        ax.set_xticks(x, categories, rotation=30, ha="right")
        ax.set_ylabel(f"{title} Chamfer ({unit})")
        ax.grid(axis="y", alpha=0.3)
        if categories:
            ax.legend(fontsize=8)
    return _save(fig, Path(path))
