"""The local pool against Ray: chore-prep items/s with 1 and 2 workers of each, and the cost of a task.

The data: a chore-synth tree (``--sequences`` × ``--frames`` frames, 4 Kinect views, 512×384 images),
every view an item at the default point counts (110 090 points, 512² crops). Each configuration
prepares all items into a fresh folder, one thread per worker: the local pool with 1 worker (in this
process) and 2 worker processes, then a local Ray
(started once; a first run of Kinect 0's items, not timed, starts its workers) with ``--workers`` 1 and 2,
i.e. at most that many tasks at once. The outputs of every run are checked to be the local pool's
bytes. The overhead per task is timed on tasks that do nothing (``--noop-tasks``), through each
executor with 2 workers.

Run: .venv/bin/python benchmarks/bench_executor.py [--sequences 2] [--frames 2] [--noop-tasks 200]
Needs Ray (``pip install 'chore-toolkit[ray]'``). Wall times include waiting for a core on a busy
machine: the load average is printed before and after.
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

from chore_eval.common.machine import machine_line
from chore_eval.common.parallel import ExecutionOptions, single_thread
from chore_eval.common.ray_executor import LOCAL, connect, import_ray
from chore_eval.synth.generate import SynthConfig, generate
from preprocessing.pipeline import prepare_dataset
from preprocessing.prepare import PrepConfig


def _noop(x: int) -> int:
    return x


def _items(out: Path) -> dict[str, bytes]:
    return {str(p.relative_to(out)): p.read_bytes() for p in sorted(out.rglob("*.npz"))}


def _prep(root: Path, out: Path, execution: ExecutionOptions, kinects: list[int] | None = None) -> float:
    """Seconds to prepare the items of ``root`` (views ``kinects``, default all) into the new folder
    ``out``."""
    start = time.perf_counter()
    summary = prepare_dataset(root, out, PrepConfig(), kinects=kinects, execution=execution, progress=False)
    seconds = time.perf_counter() - start
    assert summary.failed == 0, summary.describe()
    return seconds


def _per_task(execution: ExecutionOptions, tasks: int) -> float:
    start = time.perf_counter()
    results = dict(execution.map(_noop, list(range(tasks)), disable_progress=True))
    seconds = time.perf_counter() - start
    assert results == {i: i for i in range(tasks)}
    return seconds / tasks


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sequences", type=int, default=2)
    parser.add_argument("--frames", type=int, default=2)
    parser.add_argument("--noop-tasks", type=int, default=200)
    args = parser.parse_args()
    ray = import_ray()
    single_thread()  # one thread per worker everywhere (Ray sets OMP_NUM_THREADS=1 in its workers)
    print(machine_line())
    print(f"Ray {ray.__version__}")
    with tempfile.TemporaryDirectory(prefix="bench_executor_") as tmp:
        root = Path(tmp) / "behave"
        generate(SynthConfig(out_root=root, sequences=args.sequences, frames=args.frames, seed=0,
                             execution=ExecutionOptions(workers=2)), progress=False)
        items = 4 * args.sequences * args.frames
        seconds = {}
        for workers in (1, 2):  # 1: in this process, single-threaded like each pool or Ray worker
            seconds[f"local pool, {workers} worker{'s' * (workers > 1)}"] = _prep(
                root, Path(tmp) / f"local_{workers}", ExecutionOptions(workers=workers))
        reference = _items(Path(tmp) / "local_1")

        start = time.perf_counter()
        connect(LOCAL, num_cpus=2)
        started = time.perf_counter() - start
        warm = Path(tmp) / "ray_warm_up"
        first = _prep(root, warm, ExecutionOptions(executor="ray", workers=2), kinects=[0])
        print(f"Ray start (2 CPUs) {started:.1f} s; a first run of {items // 4} items while its workers "
              f"start (not counted) {first:.1f} s")
        for workers in (1, 2):
            name = f"Ray, {workers} worker{'s' * (workers > 1)}"
            out = Path(tmp) / f"ray_{workers}"
            seconds[name] = _prep(root, out, ExecutionOptions(executor="ray", workers=workers))
            assert _items(out) == reference, f"{name}: other bytes than the local pool's"

        base = seconds["local pool, 1 worker"]
        for name, s in seconds.items():
            print(f"chore-prep, {name + ',':<22} {items} items  {items / s:6.3f} items/s  "
                  f"({base / s:4.2f}x the local pool with 1 worker)")
        local_task = _per_task(ExecutionOptions(workers=2), args.noop_tasks)
        ray_task = _per_task(ExecutionOptions(executor="ray", workers=2), args.noop_tasks)
        print(f"overhead per task ({args.noop_tasks} tasks doing nothing, 2 workers): local pool "
              f"{1000 * local_task:.1f} ms, Ray {1000 * ray_task:.1f} ms ({ray_task / local_task:.1f}x)")
    print(machine_line())
    ray.shutdown()


if __name__ == "__main__":
    main()
