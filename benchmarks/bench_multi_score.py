"""Several prediction folders scored one by one (``score_dataset`` each) against one pass
(``score_methods``) over the same frames: each frame's GT read once, its surface samples, their KD-trees
and its contact labels drawn once for every method (see ``chore_eval.metrics.sharing``).

Both in this process, one worker and one thread, taking turns pass by pass; the rows must be identical
(compared by ``repr``, bit for bit), or the script stops. Prints the CPU, the seconds of each way (wall
and CPU, median over the passes, min-max) and their ratio.

The data: a synthetic BEHAVE-format tree (``chore-synth``, 512x384, free body model), the ``naive`` and
``mocap`` methods' predictions and, up to ``--methods``, copies of naive's with the object and the body
moved by a few centimetres per copy (so that no two folders hold the same predictions), in a temporary
folder; or ``--root`` with ``--predictions NAME=FOLDER ...``.

Run: .venv/bin/python benchmarks/bench_multi_score.py [--sequences 2] [--frames 2] [--methods 4]
[--repeats 3] [--protocol chore-paper]
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
import time
from dataclasses import replace
from pathlib import Path

os.environ.setdefault("OMP_NUM_THREADS", "1")  # a pool worker's setting

import numpy as np  # noqa: E402

from chore_eval.behave.layout import shared_root  # noqa: E402
from chore_eval.behave.predictions import read_prediction, write_prediction  # noqa: E402
from chore_eval.common.machine import machine_line  # noqa: E402
from chore_eval.common.parallel import ExecutionOptions  # noqa: E402
from chore_eval.evaluation.scoring import ScoreConfig, score_dataset, score_methods, select_frames  # noqa: E402
from chore_eval.metrics import get_protocol  # noqa: E402

ONE = ExecutionOptions(workers=1)


def _moved_copy(source: Path, target: Path, root: Path, offset: np.ndarray) -> None:
    """``source``'s Kinect-1 predictions, body and object moved by ``offset`` (metres), into ``target``."""
    config = ScoreConfig(gt_root=str(root), pred_root=str(source), method="copy", split="all")
    for task in select_frames(shared_root(str(root)), config):
        pred = read_prediction(source, task.sequence, task.frame, 1)
        person = pred.person
        person = replace(person, vertices=None if person.vertices is None else person.vertices + offset,
                         trans=None if person.trans is None else person.trans + offset)
        obj = pred.obj
        if obj is not None:
            obj = replace(obj, translation=obj.translation + offset,
                          vertices=None if obj.vertices is None else obj.vertices + offset)
        write_prediction(target, task.sequence, task.frame, 1, person=person, obj=obj)


def make_data(folder: Path, sequences: int, frames: int, methods: int) -> tuple[Path, dict[str, Path]]:
    """A synthetic tree and ``methods`` prediction folders (see the module docstring)."""
    root = folder / "behave"
    python = [sys.executable, "-m"]
    subprocess.run([*python, "chore_eval.cli.synth", str(root), "--sequences", str(sequences), "--frames",
                    str(frames), "--seed", "0"], check=True, capture_output=True)
    folders = {}
    for method in ("naive", "mocap")[:methods]:
        folders[method] = folder / method
        subprocess.run([*python, "chore_eval.cli.eval", "run", "--method", method, str(root), "-o",
                        str(folders[method]), "--split", "all"], check=True, capture_output=True)
    for copy in range(1, methods - len(folders) + 1):
        folders[f"naive+{copy}"] = folder / f"naive+{copy}"
        _moved_copy(folders["naive"], folders[f"naive+{copy}"], root, np.array([0.02, -0.01, 0.03]) * copy)
    return root, folders


def _rows(scores) -> list[list[str]]:
    return [[repr(v) for v in s.to_row().values()] for s in scores]


def timed_passes(configs: list[ScoreConfig], repeats: int) -> dict[str, np.ndarray]:
    """(repeats, 2) wall and CPU seconds of each way, the ways taking turns; stops when rows differ."""
    times: dict[str, list[tuple[float, float]]] = {"separately": [], "one pass": []}
    for _ in range(repeats):
        start, start_cpu = time.perf_counter(), time.process_time()
        alone = {c.method: _rows(score_dataset(c, ONE, progress=False)) for c in configs}
        times["separately"].append((time.perf_counter() - start, time.process_time() - start_cpu))
        start, start_cpu = time.perf_counter(), time.process_time()
        together = {m: _rows(s) for m, s in score_methods(configs, ONE, progress=False).items()}
        times["one pass"].append((time.perf_counter() - start, time.process_time() - start_cpu))
        if together != alone:
            raise SystemExit("score_methods's rows differ from score_dataset's")
    return {name: np.array(values) for name, values in times.items()}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--root", type=Path, help="an existing BEHAVE-format tree (default: synthesise one)")
    parser.add_argument("--predictions", nargs="+", metavar="NAME=FOLDER",
                        help="prediction folders for --root in the layout format")
    parser.add_argument("--sequences", type=int, default=2, help="synthetic sequences (default 2)")
    parser.add_argument("--frames", type=int, default=2, help="frames per synthetic sequence (default 2)")
    parser.add_argument("--methods", type=int, default=4, help="synthetic prediction folders (default 4)")
    parser.add_argument("--repeats", type=int, default=3, help="timed passes of each way (default 3)")
    parser.add_argument("--protocol", default="chore-paper", help="scoring protocol (default chore-paper)")
    args = parser.parse_args()
    import torch

    torch.set_num_threads(1)
    with tempfile.TemporaryDirectory() as tmp:
        if args.root is not None and args.predictions:
            root = args.root
            folders = {name: Path(path) for name, path in (p.split("=", 1) for p in args.predictions)}
        else:
            root, folders = make_data(Path(tmp), args.sequences, args.frames, args.methods)
        configs = [ScoreConfig(gt_root=str(root), pred_root=str(path), method=name, split="all",
                               protocol=get_protocol(args.protocol)) for name, path in folders.items()]
        frames = len(select_frames(shared_root(str(root)), configs[0]))
        score_dataset(configs[0], ONE, progress=False)  # warm-up: imports, body model, templates
        times = timed_passes(configs, args.repeats)
    print(machine_line())
    print(f"{frames} frames x {len(configs)} methods ({', '.join(folders)}), {args.protocol} protocol, "
          f"joints and contacts on, one worker, one thread, {args.repeats} passes of each way "
          "(median [min-max]); rows identical")

    def spread(values: np.ndarray, unit: str) -> str:
        return f"{np.median(values):7.2f}{unit} [{values.min():.2f}-{values.max():.2f}]"

    for name, values in times.items():
        print(f"{name:<22} wall {spread(values[:, 0], ' s')}  cpu {spread(values[:, 1], ' s')}  "
              f"per method and frame {1e3 * np.median(values[:, 1]) / (frames * len(configs)):.0f} ms cpu")
    ratio = times["separately"] / times["one pass"]  # per pass: both ways ran under the same load
    print(f"ratio separately / one pass  wall {spread(ratio[:, 0], 'x')}  cpu {spread(ratio[:, 1], 'x')}")


if __name__ == "__main__":
    main()
