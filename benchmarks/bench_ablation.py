"""The ablation's cost per row and per view on this CPU, and how it scales with ``--workers``.

Without ``--state``: makes a small synthetic tree (``chore-synth``, ``--sequences`` x ``--frames``,
seed 0) in a temporary folder, runs ``chore-eval --ablation`` on it once per
``--workers`` setting, each a fresh process into its own folder, and prints for each run the seconds of
every row's stages (its prediction and its scoring) with the seconds per view, then every setting's
total against the first's. With ``--state OUT/state.json``: the same table for an ablation already run
(the committed one, ``make demo``'s), from the seconds its state file recorded. The CPU model, its
vector extensions and the load average are printed beside the times; the cost of a run is about its
views times the sum of the per-view column (every stage but the report and the dataset scales with the
views), divided by the workers as far as the scaling rows say.

  python benchmarks/bench_ablation.py --state work-data/demo/ablation/state.json
  python benchmarks/bench_ablation.py [--sequences 2] [--frames 1] [--workers 1 2]
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from chore_eval.behave.predictions import read_run_record
from chore_eval.common.machine import machine_line

#: The stage kinds that belong to a row: its prediction folder and its score folder.
ROW_KINDS = ("pred", "scores")


def row_costs(state_path: Path) -> list[dict]:
    """Per row and baseline of the ablation whose ``state.json`` is ``state_path``: the recorded seconds
    of its ``pred/<row>`` and ``scores/<row>`` stages (0 when it has none: row a is scored only), the
    views its prediction folder wrote (row a: row g's) and the seconds per view. Every other stage (the
    report, the dataset, a retraining) is a row of its own, its seconds under ``other``, without views."""
    stages = json.loads(state_path.read_text(encoding="utf-8"))["stages"]
    rows: dict[str, dict] = {}
    for key, stage in stages.items():
        kind, _, name = key.partition("/")
        name = name if kind in ROW_KINDS else key
        row = rows.setdefault(name, {"row": name, "pred": 0.0, "scores": 0.0, "other": 0.0, "views": None})
        row[kind if kind in ROW_KINDS else "other"] += float(stage.get("seconds") or 0.0)
    out = state_path.parent
    views = {name: (read_run_record(out / "pred" / name) or {}).get("written") for name in rows}
    reference = views.get("g_full")
    for name, row in rows.items():
        row["views"] = views[name] or (reference if name == "a_neural_recon" else None)
        row["total"] = row["pred"] + row["scores"] + row["other"]
        row["per_view"] = row["total"] / row["views"] if row["views"] else None
    return list(rows.values())


def print_costs(rows: list[dict], title: str) -> float:
    """The table of :func:`row_costs`; returns the total seconds."""
    print(f"\n{title}")
    print("| stage | prediction s | scoring s | total s | views | s per view |")
    print("|---|---|---|---|---|---|")
    for row in rows:
        per_view = "" if row["per_view"] is None else f"{row['per_view']:.2f}"
        print(f"| {row['row']} | {row['pred']:.2f} | {row['scores']:.2f} | {row['total']:.2f} | "
              f"{row['views'] or ''} | {per_view} |")
    total = sum(row["total"] for row in rows)
    per_view = sum(row["per_view"] or 0.0 for row in rows)
    print(f"| all | | | {total:.1f} | | {per_view:.2f} |")
    return total


def run_ablation(root: Path, out: Path, workers: int) -> float:
    """``chore-eval --ablation`` on ``root`` into ``out`` in a fresh process; its wall seconds."""
    start = time.perf_counter()
    subprocess.run([sys.executable, "-m", "chore_eval.cli.eval", "--ablation", str(root), "-o", str(out),
                    "--workers", str(workers)], check=True, capture_output=True, text=True)
    return time.perf_counter() - start


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--state", type=Path,
                        help="an ablation's OUT/state.json: print its costs, run nothing")
    parser.add_argument("--sequences", type=int, default=2, help="synthetic sequences (default 2)")
    parser.add_argument("--frames", type=int, default=1, help="frames per sequence (default 1)")
    parser.add_argument("--workers", type=int, nargs="+", default=[1, 2],
                        help="--workers of each run, the first the ratios' base (default 1 2)")
    args = parser.parse_args()
    print(machine_line())
    if args.state:
        print_costs(row_costs(args.state), f"{args.state} (seconds recorded by its stages)")
        return
    with tempfile.TemporaryDirectory() as tmp:
        root = Path(tmp) / "behave"
        subprocess.run([sys.executable, "-m", "chore_eval.cli.synth", str(root), "--sequences",
                        str(args.sequences), "--frames", str(args.frames), "--seed", "0"], check=True,
                       capture_output=True)
        walls = {}
        for workers in args.workers:
            out = Path(tmp) / f"ablation-{workers}"
            walls[workers] = run_ablation(root, out, workers)
            print_costs(row_costs(out / "state.json"), f"--workers {workers}: {walls[workers]:.1f} s wall "
                        f"({machine_line().rsplit(', ', 1)[-1]} after the run)")
        base = walls[args.workers[0]]
        print("\n| workers | wall s | / first |\n|---|---|---|")
        for workers, wall in walls.items():
            print(f"| {workers} | {wall:.1f} | {wall / base:.3f} |")


if __name__ == "__main__":
    main()
