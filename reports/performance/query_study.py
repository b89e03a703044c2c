"""Issue 35's query study: does the fitter keep its accuracy with fewer field queries per step?

``subset``: a BEHAVE root of the first N sequences per category of one split of SRC (symlinks, every one
listed as ``test`` so ``chore-eval run`` and ``score`` take them all). ``compare``: per metric, the base
run's mean with its 95 % interval (sequence bootstrap) and each variant's paired mean difference with its
interval (``chore_eval.evaluation.bootstrap``), from ``OUT/score-<name>/frames.csv``.

  python reports/performance/query_study.py subset SRC DST --split train --per-category 2
  python reports/performance/query_study.py compare OUT base VARIANT...
"""

from __future__ import annotations

import argparse
import json
import os
from collections import defaultdict
from pathlib import Path

import numpy as np
import pandas as pd

from chore_eval.evaluation.bootstrap import cluster_bootstrap_mean, paired_bootstrap, paired_differences

METRICS = ("chamfer_object", "chamfer_human", "v2v_human")


def subset_root(src: Path, dst: Path, split: str, per_category: int) -> list[str]:
    """Link the first ``per_category`` sequences (sorted) of each category of ``split`` into ``dst``."""
    by_category = defaultdict(list)
    for name in sorted(json.loads((src / "split.json").read_text())[split]):
        by_category[json.loads((src / "sequences" / name / "info.json").read_text())["cat"]].append(name)
    chosen = sorted(n for names in by_category.values() for n in names[:per_category])
    (dst / "sequences").mkdir(parents=True, exist_ok=True)
    for folder in ("calibs", "objects"):
        if not (dst / folder).exists():
            os.symlink(src / folder, dst / folder)
    for name in chosen:
        if not (dst / "sequences" / name).exists():
            os.symlink(src / "sequences" / name, dst / "sequences" / name)
    (dst / "split.json").write_text(json.dumps({"train": [], "test": chosen}))
    return chosen


def compare(out: Path, base: str, variants: list[str]) -> None:
    reference = pd.read_csv(out / f"score-{base}" / "frames.csv")
    scored = reference[reference.status == "scored"]
    for metric in METRICS:
        ci = cluster_bootstrap_mean(scored[metric].to_numpy() * 100, scored["sequence"].to_numpy(),
                                    np.random.default_rng(0))
        print(f"{metric}: {base} mean {ci.estimate:.3f} cm (95 % {ci.low:.3f} to {ci.high:.3f}), "
              f"{ci.frames} views, {ci.sequences} sequences")
        for name in variants:
            frames = pd.read_csv(out / f"score-{name}" / "frames.csv")
            d = paired_bootstrap(frames, reference, metric, seed=0, key=f"{name}-{metric}", scale=100)
            pairs = paired_differences(frames, reference, metric)
            mean = float(pairs["value"].mean()) * 100
            print(f"  {name}: mean {mean:.3f} cm, paired difference {d.estimate:+.3f} (95 % {d.low:+.3f} to "
                  f"{d.high:+.3f}), median {pairs['difference'].median() * 100:+.3f}; "
                  f"{'inside' if ci.low <= mean <= ci.high else 'outside'} the {base} interval")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = parser.add_subparsers(dest="command", required=True)
    s = sub.add_parser("subset", help="a root of N sequences per category of one split")
    s.add_argument("src", type=Path)
    s.add_argument("dst", type=Path)
    s.add_argument("--split", default="train")
    s.add_argument("--per-category", type=int, default=2)
    c = sub.add_parser("compare", help="paired differences of score folders OUT/score-<name>")
    c.add_argument("out", type=Path)
    c.add_argument("base")
    c.add_argument("variants", nargs="+")
    args = parser.parse_args()
    if args.command == "subset":
        chosen = subset_root(args.src, args.dst, args.split, args.per_category)
        print(f"{len(chosen)} sequences linked into {args.dst}")
    else:
        compare(args.out, args.base, args.variants)


if __name__ == "__main__":
    main()
