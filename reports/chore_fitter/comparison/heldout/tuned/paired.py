"""Two CHORE networks on the same held-out views: the paired change of each metric, per set and pooled.

Each SET=BEFORE:AFTER argument names one set and two ``chore-paper`` score folders of the CHORE fitter
(the same views, the same fitter, two networks). Per set and over all sets together: the means before and
after, the paired mean change after − before with its 95 % percentile interval from a bootstrap over
whole sequences (:func:`chore_eval.evaluation.bootstrap.cluster_bootstrap_mean`; the pooled row
resamples the sequences of all sets together, each named with its set), and the views that got better.
Object Chamfer with the combined alignment, SMPL Chamfer with the body-only one (as ``targets.py``).
Writes ``paired.md`` and ``paired.csv`` into OUT.

  python reports/chore_fitter/comparison/heldout/tuned/paired.py s21=OLD:NEW ... -o OUT [--seed 0]
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import pandas as pd

sys.path.insert(0, str(Path(__file__).resolve().parents[2]))
from targets import paired, scored  # noqa: E402

from chore_eval.common.atomic import write_text_atomic  # noqa: E402
from chore_eval.common.rng import keyed_rng  # noqa: E402
from chore_eval.evaluation.bootstrap import cluster_bootstrap_mean  # noqa: E402

METRICS = (("chamfer_object", "object Chamfer (combined alignment)"),
           ("chamfer_human_body", "SMPL Chamfer (body-only alignment)"))


def change_rows(sets: list[tuple[str, Path, Path]], seed: int) -> list[dict]:
    """One row per metric and set, then the pooled row (set ``all``); lengths in cm."""
    rows = []
    for metric, _ in METRICS:
        pooled = pd.concat([paired(scored(before, metric), scored(after, metric))
                            .assign(sequence=lambda p, n=name: n + "/" + p["sequence"].astype(str), set=name)
                            for name, before, after in sets])
        for name, group in [*pooled.groupby("set", sort=False), ("all", pooled)]:
            change = 100 * (group["b"] - group["a"]).to_numpy()
            rng = keyed_rng(seed, metric, name)
            interval = cluster_bootstrap_mean(change, group["sequence"].to_numpy(), rng)
            rows.append({"metric": metric, "set": name, "frames": len(group),
                         "sequences": group["sequence"].nunique(), "before_cm": 100 * group["a"].mean(),
                         "after_cm": 100 * group["b"].mean(), "change_cm": interval.estimate,
                         "low_cm": interval.low, "high_cm": interval.high, "better": int((change < 0).sum())})
    return rows


def markdown(table: pd.DataFrame, command: str) -> str:
    lines = ["# Two CHORE networks on the same held-out views: the paired change", "",
             f"Made by `{command}`. Change = after − before, per view, then averaged; 95 % percentile "
             "bootstrap over whole sequences (10 000 resamples; the pooled row resamples the sequences of "
             "all sets together).", ""]
    for metric, title in METRICS:
        lines += [f"## {title}", "",
                  "| set | frames | before (cm) | after (cm) | change (cm) | 95 % interval | better |",
                  "| --- | ---: | ---: | ---: | ---: | --- | ---: |"]
        for row in table[table["metric"] == metric].itertuples():
            name = f"**{row.set}**" if row.set == "all" else row.set
            lines.append(f"| {name} | {row.frames} | {row.before_cm:.2f} | {row.after_cm:.2f} | "
                         f"{row.change_cm:+.2f} | {row.low_cm:+.2f} to {row.high_cm:+.2f} | {row.better} |")
        lines.append("")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("sets", nargs="+", metavar="SET=BEFORE:AFTER")
    parser.add_argument("-o", "--output", type=Path, required=True)
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args(argv)
    sets = []
    for spec in args.sets:
        name, _, folders = spec.partition("=")
        before, _, after = folders.partition(":")
        if not (name and before and after):
            parser.error(f"{spec!r}: expected SET=BEFORE:AFTER")
        sets.append((name, Path(before), Path(after)))
    table = pd.DataFrame(change_rows(sets, args.seed))
    args.output.mkdir(parents=True, exist_ok=True)
    command = "python reports/chore_fitter/comparison/heldout/tuned/paired.py " + " ".join(args.sets) + \
        f" -o {args.output}"
    write_text_atomic(args.output / "paired.csv", table.to_csv(index=False, float_format="%.4f"))
    write_text_atomic(args.output / "paired.md", markdown(table, command))
    print((args.output / "paired.md").read_text())
    return 0


if __name__ == "__main__":
    sys.exit(main())
