"""``make demo``: the main job on the embedded synthetic default, end to end.

1. ``chore-synth``: a small synthetic BEHAVE-format dataset (free body model, all object categories).
2. ``chore-prep --dry-run`` then ``chore-prep``: the inventory and the depth-aware training items.
3. ``chore-eval --ablation``: the CHORE fitter's ablation rows a-g (from the committed checkpoints) and
   the baselines (FrankMocap, PHOSA-style, naive) on the test split (Kinect 1), scored, with the
   ablation table and Tables 1-2 in ``reports/ablation/``.
4. ``chore-eval run --method chore``: the CHORE fitter with every default, so with its default network
   (``depth-aware-1008``; ablation row g runs the 752-item ``depth-aware.pt`` the other rows' networks
   were trained alike with).
5. ``chore-eval score`` per method (the baselines from the ablation run, CHORE from step 4) and
   ``chore-eval report``: the comparison in ``reports/demo/``.

Data goes to ``work-data/demo/`` (git-ignored); the reports are committed so the README can show them.
Each stage is a console script's ``main`` (found by its command name in the toolkit's entry points, so
the library does not import the ``preprocessing`` package it runs) called with its argument list: the
demo runs exactly the commands the README documents (printed before each stage). Finished stages are
skipped on a re-run.
"""

from __future__ import annotations

import argparse
import shlex
import sys
from collections.abc import Callable, Sequence
from pathlib import Path

from chore_eval.common.plugins import console_main

#: Human-only methods are scored with body-only Procrustes (the paper's Table 2); the others with the
#: paper's combined protocol.
HUMAN_ONLY_METHODS = ("mocap",)
#: The comparison's methods: the baselines' predictions come from the ablation run (``pred/<method>``),
#: CHORE's from its own run with the fitter's defaults.
DEMO_METHODS = ("mocap", "phosa", "naive", "chore")


def command(program: str) -> Callable[[Sequence[str]], int]:
    """The ``main`` of the toolkit's console script ``program`` (e.g. ``chore-prep``)."""
    try:
        return console_main(program)
    except LookupError as exc:
        raise SystemExit(f"demo: {exc}") from None


def _stage(title: str, program: str, argv: list[str], allow: tuple[int, ...] = ()) -> int:
    print(f"\n== {title}\n$ {program} {shlex.join(argv)}", flush=True)
    status = command(program)(argv)
    if status and status not in allow:
        raise SystemExit(f"demo: stage '{title}' failed with exit status {status}")
    return status


def run_demo(work: Path, reports: Path, ablation_reports: Path, sequences: int, frames: int, seed: int,
             workers: int | None) -> int:
    """Run every stage into ``work``, write the ablation report to ``ablation_reports`` and the
    comparison to ``reports``; 1 when an ablation stage failed (its report says which), else 0."""
    data, prep, ablation, scores = work / "behave", work / "prep", work / "ablation", work / "scores"
    jobs = [] if workers is None else ["--workers", str(workers)]
    if not (data / "split.json").is_file():
        _stage("synthesise a BEHAVE-format dataset", "chore-synth",
               [str(data), "--sequences", str(sequences), "--frames", str(frames), "--seed", str(seed),
                *jobs])
    _stage("validate it", "chore-prep", [str(data), "--dry-run"])
    _stage("preprocess the training items (depth-aware)", "chore-prep",
           [str(data), "-o", str(prep), "--seed", str(seed), *jobs])
    status = _stage("run the ablation rows and the baselines, score them, write the tables", "chore-eval",
                    ["--ablation", str(data), "-o", str(ablation), "--report-dir", str(ablation_reports),
                     "--seed", str(seed), *jobs], allow=(1,))
    _stage("fit CHORE with every default (its default network)", "chore-eval",
           ["run", "--method", "chore", str(data), "-o", str(work / "chore"), "--seed", str(seed), *jobs])
    score_dirs = []
    for method in DEMO_METHODS:
        pred = work / "chore" if method == "chore" else ablation / "pred" / method
        if not (pred / "run.json").is_file():
            print(f"\ndemo: no {method} predictions ({pred}): left out of the comparison", flush=True)
            continue
        protocol = "body-only" if method in HUMAN_ONLY_METHODS else "chore-paper"
        _stage(f"score {method}", "chore-eval",
               ["score", str(pred), "--gt", str(data), "--protocol", protocol, "--method", method,
                "-o", str(scores / method), *jobs])
        score_dirs.append(str(scores / method))
    _stage("combine the reports", "chore-eval", ["report", *score_dirs, "-o", str(reports)])
    print(f"\ndemo: reports written to {reports / 'report.md'} and {ablation_reports / 'ablation.md'}")
    return status


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m chore_eval.demo", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--work", type=Path, default=Path("work-data/demo"),
                        help="folder for the generated data, items and predictions (default work-data/demo)")
    parser.add_argument("--reports", type=Path, default=Path("reports/demo"),
                        help="folder for the comparison report (default reports/demo)")
    parser.add_argument("--ablation-reports", type=Path, default=Path("reports/ablation"),
                        help="folder for the ablation table and Tables 1-2 (default reports/ablation)")
    parser.add_argument("--sequences", type=int, default=8, help="synthetic sequences (default 8)")
    parser.add_argument("--frames", type=int, default=3, help="frames per sequence (default 3)")
    parser.add_argument("--seed", type=int, default=0, help="seed of every stage (default 0)")
    parser.add_argument("--workers", type=int, default=None, help="processes per stage (default: all cores)")
    args = parser.parse_args(argv)
    return run_demo(args.work, args.reports, args.ablation_reports, args.sequences, args.frames, args.seed,
                    args.workers)


if __name__ == "__main__":
    sys.exit(main())
