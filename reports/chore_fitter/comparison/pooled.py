"""Issue 15's two targets with the trained network, on several held-out synthetic sets and pooled.

Each SET=SCORES argument names one held-out set and its folder of ``chore-paper`` score folders per
method (``SCORES/chore``, ``SCORES/phosa``, ``SCORES/mocap``, as :mod:`targets` reads them). Per set and
over all sets together: the object-Chamfer ratio CHORE / PHOSA-style (combined alignment; the ratio of
the means) and the SMPL-Chamfer change CHORE vs the mocap input (body-only alignment), each with a 95 %
percentile interval from a bootstrap over whole sequences, paired views. The pooled bootstrap resamples
the sequences of all sets together (a sequence is named with its set, so sets whose generators drew the
same name stay apart). Writes ``pooled.md`` and ``pooled.csv`` into OUT.

  python reports/chore_fitter/comparison/pooled.py test=SCORES_A s21=SCORES_B ... -o OUT [--seed 0]
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import pandas as pd

sys.path.insert(0, str(Path(__file__).resolve().parent))
from targets import (  # noqa: E402
    OBJECT_RATIO_TARGET,
    PAPER,
    SMPL_CHANGE_TARGET,
    fmt,
    paired,
    ratio_interval,
    scored,
    verdict,
)

from chore_eval.common.atomic import write_text_atomic  # noqa: E402
from chore_eval.common.rng import keyed_rng  # noqa: E402

#: (metric, other method, row name) of the two targets.
TARGETS = (("chamfer_object", "phosa", "object"), ("chamfer_human_body", "mocap", "smpl_body"))


def set_pairs(name: str, scores: Path, metric: str, other: str) -> pd.DataFrame:
    """CHORE against ``other`` on the views both scored in one set; sequences prefixed with the set."""
    pairs = paired(scored(scores / "chore", metric), scored(scores / other, metric))
    return pairs.assign(sequence=name + "/" + pairs["sequence"].astype(str), set=name)


def summary_rows(sets: list[tuple[str, Path]], seed: int) -> list[dict]:
    """One row per target and set, then the pooled row (set ``all``)."""
    rows = []
    for metric, other, target in TARGETS:
        pooled = pd.concat([set_pairs(name, scores, metric, other) for name, scores in sets])
        for name, group in [*pooled.groupby("set", sort=False), ("all", pooled)]:
            # A set's own row draws what targets.py draws for its overall row (same interval).
            key = "pooled" if name == "all" else "all"
            ratio, low, high = ratio_interval(group, keyed_rng(seed, target, key))
            a, b = 100 * group["a"], 100 * group["b"]
            rows.append({"target": target, "set": name, "frames": len(group),
                         "sequences": group["sequence"].nunique(), "chore_cm": a.mean(), "other_cm": b.mean(),
                         "chore_median_cm": a.median(), "other_median_cm": b.median(),
                         "wins": int((a < b).sum()), "ratio": ratio, "ratio_low": low, "ratio_high": high})
    return rows


#: target, heading, the other method's name, the goal and the paper's value, and whether the row is
#: reported as a change (ratio − 1, SMPL vs mocap) rather than a ratio.
SECTIONS = (("object", "Object Chamfer, CHORE / PHOSA-style (combined alignment)", "PHOSA-style",
             OBJECT_RATIO_TARGET, PAPER["object_ratio"], False),
            ("smpl_body", "SMPL Chamfer, CHORE vs the mocap input (body-only alignment)", "mocap",
             SMPL_CHANGE_TARGET, PAPER["smpl_change_table2"], True))


def _value(ratio: float, change: bool) -> str:
    return f"{100 * (ratio - 1):+.1f} %" if change else f"{ratio:.2f}×"


def markdown(table: pd.DataFrame, command: str) -> str:
    lines = ["# Issue 15 targets on every held-out synthetic set, and pooled", "",
             f"Made by `{command}`. Intervals: 95 % percentile bootstrap over whole sequences (10000 "
             "resamples, paired views; the pooled row resamples the sequences of all sets together).", ""]
    for target, head, other, goal, paper, change in SECTIONS:
        shift = 1.0 if change else 0.0
        goal_text = f"{100 * goal:+.0f} %" if change else f"{goal}×"
        lines += [f"## {head}", "", f"Target ≤ {goal_text}; paper {_value(paper + shift, change)}.", "",
                  f"| set | frames | sequences | CHORE (cm) | {other} (cm) | medians (cm) | CHORE better "
                  f"| {'change' if change else 'ratio'} | 95 % interval | verdict |",
                  "| --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: | --- | --- |"]
        for r in table[table["target"] == target].itertuples():
            interval = (f"{_value(r.ratio_low, change)} to {_value(r.ratio_high, change)}" if change
                        else f"{fmt(r.ratio_low)}–{fmt(r.ratio_high)}")
            mark = verdict(r.ratio - shift, r.ratio_high - shift, goal)
            name = f"**{r.set}**" if r.set == "all" else r.set
            lines.append(f"| {name} | {r.frames} | {r.sequences} | {r.chore_cm:.2f} | {r.other_cm:.2f} | "
                         f"{r.chore_median_cm:.2f} / {r.other_median_cm:.2f} | {r.wins} | "
                         f"{_value(r.ratio, change)} | {interval} | {mark} |")
        lines.append("")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("sets", nargs="+", metavar="SET=SCORES",
                        help="a set's name and its folder of score folders (chore, phosa, mocap)")
    parser.add_argument("-o", "--out", type=Path, required=True, help="output folder")
    parser.add_argument("--seed", type=int, default=0, help="bootstrap seed (default 0)")
    args = parser.parse_args(argv)
    sets = []
    for item in args.sets:
        name, sep, folder = item.partition("=")
        if not sep or not name or "/" in name or name == "all":
            parser.error(f"{item!r}: expected NAME=SCORES_FOLDER (a name without '/', "
                         "and not 'all', the pooled row's)")
        sets.append((name, Path(folder)))
    table = pd.DataFrame(summary_rows(sets, args.seed))
    args.out.mkdir(parents=True, exist_ok=True)
    write_text_atomic(args.out / "pooled.csv", table.to_csv(index=False, float_format="%.5g"))
    command = "python " + " ".join([sys.argv[0], *(argv if argv is not None else sys.argv[1:])])
    write_text_atomic(args.out / "pooled.md", markdown(table, command))
    print((args.out / "pooled.md").read_text())
    return 0


if __name__ == "__main__":
    sys.exit(main())
