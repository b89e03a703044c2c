"""``chore-eval score`` per frame, all metrics on (joints, contacts), against the previous implementation.

The reference is the same ``score_frame`` with the pieces this toolkit made faster swapped back in the
same process: joints from the full body-model forward (vertices skinned too), Chamfer from plain
``cKDTree`` queries, contacts from the plain rule (signed distance of every candidate point, 5 rays), and
surface sampling that recomputes the face areas at every draw through ``rng.choice`` (the contact points
carried to the prediction by trimesh's barycentric coordinates).
Both run in one process with one thread, as a pool worker does, taking turns frame by frame; the rows
must be identical. Then the whole ``score_dataset`` on all cores (frames/s), and peak resident memory
per worker for N and 4N frames in fresh processes (bounded: no growth with the frame count).

The data: a synthetic BEHAVE-format tree (``chore-synth``, 512x384, free body model) and the ``naive``
method's predictions, made in a temporary folder unless ``--root``/``--predictions`` name existing ones.

Run: .venv/bin/python benchmarks/bench_score.py [--sequences 2] [--frames 4] [--repeats 5]
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from contextlib import contextmanager
from pathlib import Path

os.environ.setdefault("OMP_NUM_THREADS", "1")  # a pool worker's setting; the reference is measured alike

import numpy as np  # noqa: E402

import chore_eval.evaluation.scoring as scoring  # noqa: E402
import chore_eval.metrics.contacts as contacts  # noqa: E402
import chore_eval.metrics.reconstruction as reconstruction  # noqa: E402
import chore_eval.metrics.sharing as sharing  # noqa: E402
from chore_eval.behave.layout import shared_root  # noqa: E402
from chore_eval.body.model import BodyModel  # noqa: E402
from chore_eval.common.machine import fresh_process_records, machine_line, peak_rss_mib  # noqa: E402
from chore_eval.common.parallel import ExecutionOptions, default_workers  # noqa: E402
from chore_eval.geometry.distances import MeshQuery  # noqa: E402
from chore_eval.geometry.sampling import SurfaceSamples  # noqa: E402

sys.path.insert(0, str(Path(__file__).parent))
from bench_chamfer import previous_chamfer  # noqa: E402


def plain_contact_mask(body_vertices, body_faces, points, threshold=contacts.CONTACT_THRESHOLD,
                       rays=contacts.INSIDE_RAYS):
    """The previous contact rule: bounding box, then the signed distance of every candidate point."""
    points = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    body_vertices = np.asarray(body_vertices, dtype=np.float64)
    near = contacts.within_box(points, body_vertices, threshold)
    mask = np.zeros(len(points), dtype=bool)
    if near.any():
        query = MeshQuery(body_vertices, body_faces)
        candidates = points[near]
        contact = query.unsigned_distance(candidates) < threshold
        undecided = ~contact
        if undecided.any():
            contact[undecided] = query.signed_distance(candidates[undecided], nsamples=rays) < 0
        mask[near] = contact
    return mask


class PreviousSampler:
    """The previous sampling: face areas (``np.cross``) and ``rng.choice``'s checks at every draw, the
    barycentric weights recovered from the points (trimesh), as the previous contact code did."""

    def __init__(self, vertices, faces, areas=None):
        self.vertices, self.faces = np.asarray(vertices, dtype=np.float64), np.asarray(faces, dtype=np.int64)

    def sample(self, count, rng):
        from trimesh.triangles import points_to_barycentric

        tri = self.vertices[self.faces]
        areas = 0.5 * np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1)
        face_ids = rng.choice(len(self.faces), size=count, p=areas / areas.sum())
        r1, r2 = np.sqrt(rng.random(count)), rng.random(count)
        weights = np.stack([1 - r1, r1 * (1 - r2), r1 * r2], axis=1)
        points = np.einsum("nk,nkd->nd", weights, tri[face_ids])
        return SurfaceSamples(points, face_ids, points_to_barycentric(tri[face_ids], points))


class PlainPoints:
    """The GT samples as points, in place of their :class:`PointIndex` (the previous Chamfer built its
    own trees)."""

    def __init__(self, points, name="points"):
        self.points = np.asarray(points, dtype=np.float64)


@contextmanager
def previous_implementation():
    """Swap the previous joints, Chamfer, contact and sampling code into the scoring modules (this
    process)."""
    saved = (BodyModel.joints, reconstruction.chamfer_distance, contacts.contact_mask,
             reconstruction.MeshSampler, sharing.MeshSampler, contacts.MeshSampler, sharing.point_index)
    BodyModel.joints = lambda self, pose=None, betas=None, trans=None: self(pose, betas, trans).joints
    reconstruction.chamfer_distance = lambda x, y: previous_chamfer(x, y.points)
    contacts.contact_mask = plain_contact_mask
    reconstruction.MeshSampler = sharing.MeshSampler = contacts.MeshSampler = PreviousSampler
    sharing.point_index = PlainPoints
    try:
        yield
    finally:
        (BodyModel.joints, reconstruction.chamfer_distance, contacts.contact_mask, reconstruction.MeshSampler,
         sharing.MeshSampler, contacts.MeshSampler, sharing.point_index) = saved


def make_data(folder: Path, sequences: int, frames: int) -> tuple[Path, Path]:
    root, predictions = folder / "behave", folder / "predictions"
    python = [sys.executable, "-m"]
    subprocess.run([*python, "chore_eval.cli.synth", str(root), "--sequences", str(sequences), "--frames",
                    str(frames), "--seed", "0"], check=True, capture_output=True)
    subprocess.run([*python, "chore_eval.cli.eval", "run", "--method", "naive", str(root), "-o",
                    str(predictions), "--split", "all"], check=True, capture_output=True)
    return root, predictions


def _config(root: Path, predictions: Path) -> scoring.ScoreConfig:
    return scoring.ScoreConfig(gt_root=str(root), pred_root=str(predictions), method="naive", split="all",
                               min_visibility=0.0)


def _clean(row: dict) -> dict:
    return {k: (None if isinstance(v, float) and np.isnan(v) else v) for k, v in row.items()}


def memory_run(root: Path, predictions: Path, count: int) -> None:
    """Score ``count`` frames (cycling through the tree) in this process; print the peak RSS as JSON."""
    config = _config(root, predictions)
    tasks = scoring.select_frames(shared_root(str(root)), config)
    for i in range(count):
        scoring.score_frame(tasks[i % len(tasks)], config)
    print(json.dumps({"frames": count, "peak_rss_mib": peak_rss_mib()}))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--root", type=Path, help="an existing BEHAVE-format tree (default: synthesise one)")
    parser.add_argument("--predictions", type=Path, help="predictions for --root in the layout format")
    parser.add_argument("--sequences", type=int, default=2, help="synthetic sequences (default 2)")
    parser.add_argument("--frames", type=int, default=4, help="frames per synthetic sequence (default 4)")
    parser.add_argument("--repeats", type=int, default=5, help="timed passes over the frames (default 5)")
    parser.add_argument("--memory-run", type=int, help=argparse.SUPPRESS)
    args = parser.parse_args()
    import torch

    torch.set_num_threads(1)
    with tempfile.TemporaryDirectory() as tmp:
        root, predictions = args.root, args.predictions
        if root is None or predictions is None:
            root, predictions = make_data(Path(tmp), args.sequences, args.frames)
        if args.memory_run:
            memory_run(root, predictions, args.memory_run)
            return
        config = _config(root, predictions)
        tasks = scoring.select_frames(shared_root(str(root)), config)
        passes: dict[str, list[tuple[float, float]]] = {"ours": [], "ref": []}  # (wall, cpu) per frame
        for task in tasks[:1]:  # warm-up: caches, first imports
            scoring.score_frame(task, config)
        for _ in range(args.repeats):
            totals = {"ours": [0.0, 0.0], "ref": [0.0, 0.0]}
            for task in tasks:
                for name in ("ours", "ref"):
                    start, start_cpu = time.perf_counter(), time.process_time()
                    if name == "ref":
                        with previous_implementation():
                            row = scoring.score_frame(task, config).to_row()
                    else:
                        row = scoring.score_frame(task, config).to_row()
                    totals[name][0] += time.perf_counter() - start
                    totals[name][1] += time.process_time() - start_cpu
                    if name == "ours":
                        ours_row = row
                    elif _clean(row) != _clean(ours_row):
                        raise SystemExit(f"rows differ for {task.sequence}/{task.frame}: {row} vs {ours_row}")
                    if row["status"] != "scored":
                        raise SystemExit(f"{task.sequence}/{task.frame}: {row['status']} {row['message']}")
            for name, (wall, cpu) in totals.items():
                passes[name].append((wall / len(tasks), cpu / len(tasks)))
        print(machine_line())
        print(f"{len(tasks)} frames (free body model, naive predictions), chore-paper protocol, joints and "
              f"contacts on, one thread, {args.repeats} passes (median [min-max]); rows identical to the "
              "previous implementation's")
        ours, ref = np.array(passes["ours"]) * 1e3, np.array(passes["ref"]) * 1e3
        ratios = ref / ours  # per pass: both ran under the same load

        def spread(values: np.ndarray, unit: str) -> str:
            return f"{np.median(values):7.1f}{unit} [{values.min():.1f}-{values.max():.1f}]"

        print(f"per frame, ours        wall {spread(ours[:, 0], ' ms')}  cpu {spread(ours[:, 1], ' ms')}")
        print(f"per frame, previous    wall {spread(ref[:, 0], ' ms')}  cpu {spread(ref[:, 1], ' ms')}")
        print(f"ratio previous / ours  wall {spread(ratios[:, 0], 'x')}  cpu {spread(ratios[:, 1], 'x')}")

        workers = default_workers()
        start = time.perf_counter()
        rows = scoring.score_dataset(config, execution=ExecutionOptions(workers=workers), progress=False)
        elapsed = time.perf_counter() - start
        print(f"score_dataset, {workers} workers: {len(rows) / elapsed:6.2f} frames/s (pool start included)")
        peaks = fresh_process_records(
            lambda count: [sys.executable, __file__, "--root", str(root), "--predictions", str(predictions),
                           "--memory-run", str(count)],
            (len(tasks), 4 * len(tasks)))
        print("peak resident memory of one scoring process: " + ", ".join(
            f"{p['peak_rss_mib']:.0f} MiB after {p['frames']} frames" for p in peaks))


if __name__ == "__main__":
    main()
