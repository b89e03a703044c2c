"""Where the time of ``chore-prep`` (per item), ``chore-eval score`` (per frame) and Chamfer goes.

cProfile with a CPU-time clock (this machine is shared: wall time includes waiting for a core), one
thread, as a pool worker runs. Each summary lists the functions by their own CPU time and by their
cumulative CPU time, per item or frame. ``--previous`` profiles the previous implementations the
benchmarks keep as references (scoring: full body forward for joints, plain cKDTree Chamfer, signed
distance for every contact candidate; prep: Open3D's BVH for the UDFs).

  python reports/performance/profile_commands.py prep  --out reports/performance/prep_after.txt
  python reports/performance/profile_commands.py score --root BEHAVE --predictions PRED [--previous] --out ...
  python reports/performance/profile_commands.py chamfer [--previous] --out ...
"""

from __future__ import annotations

import argparse
import cProfile
import io
import os
import pstats
import sys
import tempfile
import time
from contextlib import nullcontext
from pathlib import Path

os.environ.setdefault("OMP_NUM_THREADS", "1")

REPO = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(REPO / "benchmarks"))

from chore_eval.common.machine import machine_line  # noqa: E402


def _summary(profile: cProfile.Profile, units: int, unit: str, title: str, wall: float, cpu: float) -> str:
    out = io.StringIO()
    out.write(f"{title}\n{machine_line()}\n")
    out.write(f"per {unit}: wall {wall / units * 1e3:.1f} ms, CPU {cpu / units * 1e3:.1f} ms "
              f"({units} {unit}s profiled; cProfile adds its overhead to both)\n\n")
    for key in ("tottime", "cumulative"):
        out.write(f"--- by {key} (seconds over all {units} {unit}s) ---\n")
        stats = pstats.Stats(profile, stream=out)
        stats.strip_dirs().sort_stats(key).print_stats(22)
    return out.getvalue()


def _run(fn, repeats: int) -> tuple[cProfile.Profile, float, float]:
    fn()  # warm-up: imports, caches
    profile = cProfile.Profile(time.process_time)
    start, start_cpu = time.perf_counter(), time.process_time()
    profile.enable()
    for _ in range(repeats):
        fn()
    profile.disable()
    return profile, time.perf_counter() - start, time.process_time() - start_cpu


def profile_prep(repeats: int, previous: bool) -> str:
    import bench_prep

    import preprocessing.labels as labels
    from chore_eval.model.variants import DEPTH_AWARE
    from preprocessing.prepare import ItemTask, PrepConfig, prepare_item

    if previous:
        labels.FASTEST_ENGINE = "open3d"

    with tempfile.TemporaryDirectory() as tmp:
        root = Path(tmp) / "behave"
        bench_prep.write_tree(root, 1)
        task = ItemTask(str(root), str(Path(tmp) / "prep"), bench_prep.SEQUENCE, "t0001.000", 1,
                        PrepConfig(variants=(DEPTH_AWARE,)), overwrite=True)
        profile, wall, cpu = _run(lambda: prepare_item(task), repeats)
    which = "previous implementation: Open3D UDFs" if previous else "this implementation: FCPW UDFs"
    return _summary(profile, repeats, "item",
                    f"chore-prep, one depth-aware item (2048x1536, 110 090 points; {which})", wall, cpu)


def profile_score(root: Path, predictions: Path, previous: bool) -> str:
    import bench_score

    import chore_eval.evaluation.scoring as scoring
    from chore_eval.behave.layout import shared_root

    config = bench_score._config(root, predictions)
    tasks = scoring.select_frames(shared_root(str(root)), config)
    with bench_score.previous_implementation() if previous else nullcontext():
        profile, wall, cpu = _run(lambda: [scoring.score_frame(t, config) for t in tasks], 1)
    which = "previous implementation" if previous else "this implementation"
    return _summary(profile, len(tasks), "frame", f"chore-eval score per frame, all metrics on ({which})",
                    wall, cpu)


def profile_chamfer(previous: bool, repeats: int) -> str:
    import numpy as np
    from bench_chamfer import previous_chamfer

    from chore_eval.metrics import chamfer_distance

    rng = np.random.default_rng(0)
    x, y = rng.normal(size=(10_000, 3)), rng.normal(size=(10_000, 3))
    x, y = 0.5 * x / np.linalg.norm(x, axis=1, keepdims=True), 0.52 * y / np.linalg.norm(y, axis=1,
                                                                                          keepdims=True)
    fn = (lambda: previous_chamfer(x, y)) if previous else (lambda: chamfer_distance(x, y, workers=1))
    profile, wall, cpu = _run(fn, repeats)
    which = "previous implementation" if previous else "this implementation, 1 thread"
    return _summary(profile, repeats, "call", f"Chamfer of two 10 000-point sets ({which})", wall, cpu)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("what", choices=["prep", "score", "chamfer"])
    parser.add_argument("--root", type=Path, help="score: BEHAVE-format tree")
    parser.add_argument("--predictions", type=Path, help="score: predictions of a method for --root")
    parser.add_argument("--previous", action="store_true", help="profile the previous implementation")
    parser.add_argument("--repeats", type=int, default=3, help="items / calls profiled (default 3)")
    parser.add_argument("--out", type=Path, help="write the summary here (default: stdout)")
    args = parser.parse_args()
    import torch

    torch.set_num_threads(1)
    if args.what == "prep":
        text = profile_prep(args.repeats, args.previous)
    elif args.what == "score":
        if args.root is None or args.predictions is None:
            parser.error("score needs --root and --predictions")
        text = profile_score(args.root, args.predictions, args.previous)
    else:
        text = profile_chamfer(args.previous, 20 * args.repeats)
    if args.out:
        args.out.write_text(text)
    else:
        print(text)


if __name__ == "__main__":
    main()
