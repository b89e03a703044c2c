"""Seconds per view of ``chore-eval run --method chore`` over many views: one worker against the default
(one worker per core, each fit on one torch thread), alone and beside a process spinning on one core.

A synthetic tree (``--sequences`` × ``--frames`` frames, every split, Kinect 1, seed ``--seed``) is made
in a temporary folder; each run is a fresh ``chore-eval run`` process with the committed default network
and the ``fast`` profile into its own folder; the runs alternate, ``--repeats`` times. Printed: the
median wall seconds per view, the ratio to the first row (``--workers 1`` alone, the reference run),
and whether every prediction file is byte-identical to the reference's (else the largest vertex
difference of their meshes). The CPU model, its vector
extensions and the load average are printed beside the times. To time it as on a CPU without AVX-512
or native bfloat16, run it with ``ATEN_CPU_CAPABILITY=avx2 MKL_ENABLE_INSTRUCTIONS=AVX2
ONEDNN_MAX_CPU_ISA=AVX2`` in the environment and ``--precision float32``.

  python benchmarks/bench_fit_views.py [--sequences 4] [--frames 2] [--repeats 1] [--seed 11]
      [--precision auto|float32|bfloat16]
"""

from __future__ import annotations

import argparse
import contextlib
import io
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import trimesh
from bench_fit import BusyCore, load_average

from chore_eval.common.machine import machine_line
from chore_eval.common.parallel import ExecutionOptions, default_workers
from chore_eval.synth.generate import SynthConfig, generate

PREDICTION_FILES = ("*/*/k1.person.pkl", "*/*/k1.object.pkl", "*/*/k1.person.ply", "*/*/k1.object.ply")


def run_views(root: Path, out: Path, workers: int, precision: str) -> float:
    """Wall seconds of one ``chore-eval run --method chore`` over every view of ``root``."""
    start = time.perf_counter()
    subprocess.run([sys.executable, "-m", "chore_eval.cli.eval", "run", "--method", "chore", str(root),
                    "-o", str(out), "--split", "all", "--kinect", "1", "--workers", str(workers),
                    "--chore-precision", precision, "--no-render"], check=True, capture_output=True)
    return time.perf_counter() - start


def predictions(out: Path) -> dict[str, bytes]:
    """Every prediction file of a run folder, by its path relative to the folder."""
    return {str(path.relative_to(out)): path.read_bytes()
            for pattern in PREDICTION_FILES for path in out.glob(pattern)}


def largest_difference(a: dict[str, bytes], b: dict[str, bytes]) -> float:
    """The largest vertex difference (metres) between the meshes (``.ply``) of two runs' predictions."""
    largest = 0.0
    for name in sorted(set(a) & set(b)):
        if name.endswith(".ply"):
            va = trimesh.load(io.BytesIO(a[name]), file_type="ply", process=False).vertices
            vb = trimesh.load(io.BytesIO(b[name]), file_type="ply", process=False).vertices
            largest = max(largest, float(np.abs(va - vb).max()))
    return largest


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--sequences", type=int, default=4, help="synthetic sequences (default 4)")
    parser.add_argument("--frames", type=int, default=2, help="frames per sequence (default 2)")
    parser.add_argument("--repeats", type=int, default=1, help="alternating runs per setting (default 1)")
    parser.add_argument("--seed", type=int, default=11, help="the synthetic tree's seed (default 11)")
    parser.add_argument("--precision", choices=("auto", "float32", "bfloat16"), default="auto",
                        help="--chore-precision of the runs (default auto)")
    args = parser.parse_args()
    cores = default_workers()
    settings = [("1 worker, alone", 1, False), (f"{cores} workers, alone", cores, False),
                ("1 worker, busy core", 1, True), (f"{cores} workers, busy core", cores, True)]
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp)
        config = SynthConfig(out_root=folder / "behave", sequences=args.sequences, frames=args.frames,
                             image_scale=0.25, seed=args.seed, execution=ExecutionOptions(workers=1))
        generate(config, progress=False)
        print(f"{machine_line()}; --chore-precision {args.precision}")
        seconds: dict[str, list[float]] = {name: [] for name, *_ in settings}
        loads, outputs = [], {}
        for _ in range(args.repeats):
            for name, workers, busy in settings:
                out = folder / f"run-{len(loads)}"
                with BusyCore() if busy else contextlib.nullcontext():
                    seconds[name].append(run_views(config.out_root, out, workers, args.precision))
                loads.append(load_average())
                outputs.setdefault(name, predictions(out))
        views = len(outputs[settings[0][0]]) // len(PREDICTION_FILES)
        base = statistics.median(seconds[settings[0][0]])
        print(f"\n{views} views (the `fast` profile, the default network), median of {args.repeats} "
              f"alternating runs; load average {min(loads):.1f}–{max(loads):.1f} during the runs")
        print("| run | workers | seconds per view | total / reference | predictions vs reference |")
        print("|---|---|---|---|---|")
        for name, workers, _ in settings:
            total = statistics.median(seconds[name])
            same = outputs[name] == outputs[settings[0][0]]
            verdict = "identical" if same else \
                f"max {largest_difference(outputs[name], outputs[settings[0][0]]):.1e} m"
            print(f"| {name} | {workers} | {total / views:.2f} | {total / base:.3f} | {verdict} |")


if __name__ == "__main__":
    main()
