"""chore-prep performance: one item end to end, its distance-and-label stage against a reference
pipeline of the kind CHORE used, and throughput with 1 and 2 workers.

The reference stage is libigl ``signed_distance`` to the human mesh and to the object mesh plus
trimesh's nearest-vertex query (``mesh.nearest.vertex``) for the part labels, on the same points; the
benchmark checks both give the same values (|S| vs our UDF to 1e-5 m, identical labels) and prints the
ratio. The reference item runs ``prepare_item`` end to end with the reference stage in place of ours
(everything else, from reading the files to writing the npz, is the same code), and its time over our
item's is the item ratio. The previous engine of this toolkit (Open3D's BVH for the UDFs) is timed too.
Every timing is repeated ``--repeats`` times, interleaved, and printed as median [min–max]; ratios are
taken repeat by repeat. Then throughput with 1 and 2 workers (items/s and CPU per item), the peak
resident memory of the largest worker, and the peak of one process preparing N and 4N items (bounded:
no growth with the item count). ``--throughput-only`` skips the comparison with the reference.

The data: a BEHAVE-format tree at full resolution (2048×1536 images) with the shipped free body model
(13 718 vertices, 27 420 triangles) posed per frame and a 1 280-triangle object.

Run: .venv/bin/python benchmarks/bench_prep.py [--points 10000,49000,50000] [--frames 4] [--repeats 3]
Wall times include waiting for a core on a busy machine; CPU times (this process, all threads) do not.
Needs libigl for the reference (``pip install libigl``; benchmark only, not a toolkit dependency).
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import sys
import tempfile
import time
from collections.abc import Iterator
from pathlib import Path

import cv2
import numpy as np
import torch
import trimesh

from chore_eval.behave import BehaveRoot, pose_object
from chore_eval.behave import writer as bw
from chore_eval.body import load_body_model
from chore_eval.common.machine import fresh_process_records, machine_line, peak_rss_mib
from chore_eval.common.parallel import ExecutionOptions
from chore_eval.common.rng import keyed_rng
from chore_eval.geometry.camera import (
    KINECT_COLOR_SIZE,
    invert_rigid,
    kinect_color_intrinsics,
    project,
    transform_points,
)
from chore_eval.geometry.rotations import axis_angle_to_matrix
from chore_eval.model.variants import DEPTH_AWARE, apply_transform, variant_transform
from preprocessing.labels import point_targets
from preprocessing.pipeline import prepare_dataset
from preprocessing.prepare import ItemTask, PrepConfig, load_view_inputs, prepare_item
from preprocessing.queries import concatenate_meshes, sample_query_points
from preprocessing.targets import QuerySettings

SEQUENCE = "Date01_Sub01_boxsmall"
CENTER = np.array([0.0, 0.0, 2.6])


def _kinect_pose(kinect: int) -> tuple[np.ndarray, np.ndarray]:
    R = axis_angle_to_matrix(np.array([0.0, np.radians(-40.0 * kinect), 0.0]))
    return R, CENTER - R @ np.array([0.0, 0.0, CENTER[2]])


def _mask(points: np.ndarray, K: np.ndarray) -> np.ndarray:
    mask = np.zeros(KINECT_COLOR_SIZE[::-1], np.uint8)
    uv = np.round(project(points, K)).astype(np.int32)
    cv2.fillConvexPoly(mask, cv2.convexHull(uv), 1)
    return mask.astype(bool)


def write_tree(root: Path, frames: int, kinects: int = 2, seed: int = 0) -> None:
    """A BEHAVE-format tree: ``frames`` frames × ``kinects`` views, free body model, ellipsoid object."""
    rng = np.random.default_rng(seed)
    K = kinect_color_intrinsics()
    model = load_body_model("free", "male")
    for k in range(kinects):
        bw.write_intrinsics(
            root, k, K, KINECT_COLOR_SIZE, K, KINECT_COLOR_SIZE, color_to_depth=(np.eye(3), np.zeros(3))
        )
        bw.write_config(root, "Date01", k, *_kinect_pose(k))
    sphere = trimesh.creation.icosphere(subdivisions=3)
    template = np.asarray(sphere.vertices) * [0.3, 0.2, 0.25]
    bw.write_template(root, "boxsmall", template, sphere.faces)
    bw.write_sequence_info(root, SEQUENCE, list(range(kinects)), "male", "boxsmall")
    for index in range(frames):
        frame_dir = root / "sequences" / SEQUENCE / bw.frame_name(float(index + 1))
        pose = np.concatenate([[np.pi, 0, 0], rng.normal(0, 0.15, 153)])
        betas, trans = rng.normal(0, 0.5, 10), CENTER + rng.uniform(-0.2, 0.2, 3)
        person = model.pose_arrays(pose, betas, trans).vertices
        bw.write_person_fit(frame_dir, pose, betas, trans, person, model.faces)
        angle, obj_trans = rng.normal(0, 0.5, 3), trans + [0.4, 0.3, -0.3]
        obj = pose_object(template, angle, obj_trans)
        bw.write_object_fit(frame_dir, "boxsmall", angle, obj_trans, obj, sphere.faces)
        for k in range(kinects):
            R, t = invert_rigid(*_kinect_pose(k))
            person_mask = _mask(transform_points(person, R, t), K)
            obj_mask = _mask(transform_points(obj, R, t), K) & ~person_mask
            color = rng.integers(0, 256, (KINECT_COLOR_SIZE[1], KINECT_COLOR_SIZE[0], 3), dtype=np.uint8)
            color = cv2.GaussianBlur(color, (0, 0), 3)  # photo-like, so jpg decoding costs what it does
            bw.write_view(frame_dir, k, color=color, person_mask=person_mask, obj_mask=obj_mask)
    bw.write_split(root, [SEQUENCE], [])


def reference_stage(points, human_v, human_f, part_labels, obj_v, obj_f, sign_type: str = "default"):
    """CHORE-style: libigl signed distance to both meshes (its default sign type, generalised winding
    number, as CHORE called it; or "unsigned"), trimesh nearest vertex for parts."""
    import igl

    kind = {"default": igl.SIGNED_DISTANCE_TYPE_DEFAULT, "unsigned": igl.SIGNED_DISTANCE_TYPE_UNSIGNED}[
        sign_type
    ]
    s_h, *_ = igl.signed_distance(points, human_v, human_f, sign_type=kind)
    s_o, *_ = igl.signed_distance(points, obj_v, obj_f, sign_type=kind)
    _, vertex = trimesh.Trimesh(human_v, human_f, process=False).nearest.vertex(points)
    return np.abs(s_h), np.abs(s_o), part_labels[vertex]


def reference_point_targets(points, human_v, human_f, part_labels, obj_v, obj_f) -> dict[str, np.ndarray]:
    """:func:`preprocessing.labels.point_targets` done the reference way (for a reference item)."""
    udf_h, udf_o, parts = reference_stage(
        np.asarray(points, np.float64), human_v, human_f, np.asarray(part_labels), obj_v, obj_f
    )
    return {"udf_human": udf_h.astype(np.float32), "udf_object": udf_o.astype(np.float32),
            "parts": parts.astype(np.uint8)}


@contextlib.contextmanager
def reference_targets() -> Iterator[None]:
    """Within: ``prepare_item`` computes its point targets with the reference stage (all else ours)."""
    import preprocessing.targets as targets

    saved, targets.point_targets = targets.point_targets, reference_point_targets
    try:
        yield
    finally:
        targets.point_targets = saved


def brute_force_udf(point: np.ndarray, vertices: np.ndarray, faces: np.ndarray) -> float:
    """Exact distance from one point to a mesh: trimesh's closest point on every triangle."""
    from trimesh.triangles import closest_point

    tri = vertices[faces]
    pp = np.repeat(point[None], len(tri), axis=0)
    return float(np.linalg.norm(closest_point(tri, pp) - pp, axis=1).min())


def our_stage(points, human_v, human_f, part_labels, obj_v, obj_f):
    targets = point_targets(points, human_v, human_f, part_labels, obj_v, obj_f)
    return targets["udf_human"], targets["udf_object"], targets["parts"]


def previous_stage(points, human_v, human_f, part_labels, obj_v, obj_f):
    """This toolkit's stage before FCPW: the same, with Open3D's BVH for the UDFs."""
    import preprocessing.labels as labels

    saved, labels.FASTEST_ENGINE = labels.FASTEST_ENGINE, "open3d"
    try:
        return our_stage(points, human_v, human_f, part_labels, obj_v, obj_f)
    finally:
        labels.FASTEST_ENGINE = saved


def memory_run(root: Path, out: Path, items: int) -> None:
    """Prepare ``items`` items (cycling through the tree's views) in this process; print its peak RSS."""
    config = PrepConfig(variants=(DEPTH_AWARE,))
    views = [(f, k) for f in sorted(p.name for p in (root / "sequences" / SEQUENCE).iterdir() if p.is_dir())
             for k in (0, 1)]
    for i in range(items):
        frame, kinect = views[i % len(views)]
        rows = prepare_item(ItemTask(str(root), str(out), SEQUENCE, frame, kinect, config, overwrite=True))
        assert rows[0].status == "done", rows
    print(json.dumps({"items": items, "peak_rss_mib": peak_rss_mib()}))


def _timed(fn) -> tuple[float, float, object]:
    """(wall seconds, CPU seconds of this process, all threads, value) of one call."""
    start, start_cpu = time.perf_counter(), time.process_time()
    value = fn()
    return time.perf_counter() - start, time.process_time() - start_cpu, value


def _process_tree_cpu() -> float:
    """CPU seconds of this process and of its waited-for children (pool workers once shut down)."""
    t = os.times()
    return t.user + t.system + t.children_user + t.children_system


def _spread(values) -> str:
    """``median [min–max]`` of a sequence of numbers, as printed."""
    v = np.asarray(values, dtype=np.float64)
    return f"{np.median(v):.2f} [{v.min():.2f}–{v.max():.2f}]"


def _line(name: str, times: dict, baseline: dict | None = None) -> str:
    """A result line: median [min–max] wall and CPU ms over the repeats; with ``baseline`` (ours), the
    per-repeat ratios times / baseline (how many times slower), median [min–max]."""
    text = (f"{name:<48} wall {_spread(np.multiply(times['wall'], 1e3))} ms  "
            f"cpu {_spread(np.multiply(times['cpu'], 1e3))} ms")
    if baseline is None:
        return text
    ratio = {k: np.divide(times[k], baseline[k]) for k in ("wall", "cpu")}
    return text + f"\n{'':<48} ratio wall {_spread(ratio['wall'])}x  cpu {_spread(ratio['cpu'])}x"


def item_comparison(root: Path, out: Path, config: PrepConfig, counts: tuple[int, ...],
                    repeats: int) -> None:
    """Time our stage and item against the reference stage and item (values checked); print."""
    frame = "t0001.000"
    inputs = load_view_inputs(BehaveRoot(root), SEQUENCE, frame, 1)
    g = inputs.geometry
    scale, shift = variant_transform(DEPTH_AWARE, g.body_center)
    human, obj = (
        apply_transform(g.human_vertices, scale, shift),
        apply_transform(g.object_vertices, scale, shift),
    )
    verts, faces = concatenate_meshes(
        [(g.human_vertices, g.human_faces), (g.object_vertices, g.object_faces)]
    )
    points, _ = sample_query_points(
        verts, faces, keyed_rng(0, SEQUENCE, frame, 1), counts=counts, scale=scale, shift=shift
    )
    points = points.astype(np.float32).astype(np.float64)
    stage_args = (points, human, g.human_faces, np.asarray(g.part_labels), obj, g.object_faces)

    task = ItemTask(str(root), str(out), SEQUENCE, frame, 1, config, overwrite=True)

    def reference_item() -> list:
        with reference_targets():
            return prepare_item(task)

    runs = {
        "ours": lambda: our_stage(*stage_args),
        "previous": lambda: previous_stage(*stage_args),
        "libigl default": lambda: reference_stage(*stage_args),
        "libigl unsigned": lambda: reference_stage(*stage_args, sign_type="unsigned"),
        "item": lambda: prepare_item(task),
        "reference item": reference_item,
    }
    values = {name: fn() for name, fn in runs.items()}  # warm-up (imports, caches); values compared
    times = {name: {"wall": [], "cpu": []} for name in runs}
    for _ in range(repeats):  # interleaved, so a change of load hits every variant alike
        for name, fn in runs.items():
            wall, cpu, _ = _timed(fn)
            times[name]["wall"].append(wall)
            times[name]["cpu"].append(cpu)
    ours, prev, ref, rows = values["ours"], values["previous"], values["libigl default"], values["item"]
    assert rows[0].status == "done" and values["reference item"][0].status == "done", rows
    gap = max(float(np.abs(prev[k] - ours[k]).max()) for k in (0, 1))
    if not np.array_equal(prev[2], ours[2]) or gap > 1e-6:
        raise SystemExit("the previous (Open3D) stage disagrees with ours beyond float32 rounding")
    same_labels = float(np.mean(ours[2] == ref[2]))
    if same_labels < 1.0:
        raise SystemExit(f"part labels differ on {1 - same_labels:.4%} of the points")
    # libigl is occasionally off on a handful of points; settle every disagreement by brute force.
    udf_gap, disputed = 0.0, 0
    for k, (vertices, faces) in enumerate(((human, g.human_faces), (obj, g.object_faces))):
        gap = np.abs(ours[k] - ref[k])
        udf_gap = max(udf_gap, float(gap.max()))
        for i in np.flatnonzero(gap > 1e-5):
            disputed += 1
            if abs(brute_force_udf(points[i], vertices, faces) - ours[k][i]) > 1e-5:
                raise SystemExit(f"our UDF is wrong at point {i}: {ours[k][i]} (libigl {ref[k][i]})")
    n = len(points)
    print(
        f"item: {n} query points, human {len(g.human_vertices)} v / {len(g.human_faces)} f, "
        f"object {len(g.object_vertices)} v / {len(g.object_faces)} f, images 2048x1536"
    )
    print(
        f"values: part labels identical; UDFs equal to 1e-5 m except {disputed} of {2 * n} values where "
        f"libigl is off by up to {udf_gap * 1e3:.2f} mm and a brute-force check agrees with ours"
    )
    print(f"{machine_line()}: wall times include waiting for the CPU; CPU times do not")
    ours_t, item_t = times["ours"], times["item"]
    print(f"median [min–max] over {repeats} interleaved repeats; ratios per repeat")
    print(_line("distance+label stage, ours", ours_t))
    print(_line("  previous, Open3D BVH (values to 1e-6)", times["previous"], ours_t))
    print(_line("  reference, libigl default (winding number)", times["libigl default"], ours_t))
    print(_line("  reference, libigl unsigned (fastest libigl)", times["libigl unsigned"], ours_t))
    print(_line("one item end to end (depth-aware), ours", item_t))
    print(_line("  reference item end to end (libigl default stage)", times["reference item"], item_t))


def throughput(root: Path, out: Path, config: PrepConfig, items: int, repeats: int) -> None:
    """items/s (wall) and CPU seconds per item (this process and its reaped pool workers, all threads) of
    ``prepare_dataset`` with 1 and 2 workers; print. On a shared machine the CPU per item is the steady
    figure: items/s then measures the share of the cores the run got."""
    rates: dict[str, list[float]] = {}
    cpu_per_item: dict[str, list[float]] = {}
    # One worker runs in-process, where Open3D's queries use every core unless OMP_NUM_THREADS
    # says otherwise; the single-threaded run is the baseline that worker scaling is measured from.
    for _ in range(repeats):
        for name, workers, threads in (
            ("1 worker, 1 thread", 1, "1"),
            ("1 worker", 1, None),
            ("2 workers", 2, None),
        ):
            saved = os.environ.pop("OMP_NUM_THREADS", None)
            if threads is not None:
                os.environ["OMP_NUM_THREADS"] = threads
            start, start_cpu = time.perf_counter(), _process_tree_cpu()
            try:
                summary = prepare_dataset(root, out, config, execution=ExecutionOptions(workers=workers),
                                          overwrite=True, progress=False)
            finally:
                os.environ.pop("OMP_NUM_THREADS", None)
                if saved is not None:
                    os.environ["OMP_NUM_THREADS"] = saved
            assert summary.done == items, summary
            rates.setdefault(name, []).append(items / (time.perf_counter() - start))
            cpu_per_item.setdefault(name, []).append((_process_tree_cpu() - start_cpu) / items)
    for name, values in rates.items():
        print(f"throughput, {name + ',':<20} {items} items (depth-aware)  {_spread(values)} items/s, "
              f"CPU {_spread(np.multiply(cpu_per_item[name], 1e3))} ms per item")
    for name in ("1 worker", "2 workers"):
        scaling = np.divide(rates[name], rates["1 worker, 1 thread"])
        print(f"throughput scaling, {name:<9} / 1 worker, 1 thread, per repeat  {_spread(scaling)}x")


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument(
        "--points", default="10000,49000,50000", help="points per sigma set (default as CHORE)"
    )
    parser.add_argument("--frames", type=int, default=4, help="frames in the tree (2 views each; default 4)")
    parser.add_argument("--repeats", type=int, default=3,
                        help="timed repetitions, median [min–max] reported (default 3)")
    parser.add_argument("--throughput-only", action="store_true",
                        help="only throughput and memory (skip the comparison with the libigl reference)")
    parser.add_argument("--memory-run", nargs=3, metavar=("ROOT", "OUT", "ITEMS"), help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.memory_run:
        memory_run(Path(args.memory_run[0]), Path(args.memory_run[1]), int(args.memory_run[2]))
        return
    try:
        import igl  # noqa: F401
    except ImportError:
        raise SystemExit("bench_prep needs libigl for its reference: .venv/bin/pip install libigl") from None
    counts = tuple(int(c) for c in args.points.split(","))
    config = PrepConfig(variants=(DEPTH_AWARE,), queries=QuerySettings(counts=counts))
    torch.set_num_threads(1)

    with tempfile.TemporaryDirectory() as tmp:
        root, out = Path(tmp) / "behave", Path(tmp) / "prep"
        write_tree(root, args.frames)
        if not args.throughput_only:
            item_comparison(root, out, config, counts, args.repeats)
        items = 2 * args.frames
        throughput(root, out, config, items, args.repeats)
        print(f"peak resident memory: this process {peak_rss_mib():.0f} MiB, largest worker "
              f"{peak_rss_mib(children=True):.0f} MiB")
        peaks = fresh_process_records(
            lambda count: [sys.executable, __file__, "--memory-run", str(root), str(out), str(count)],
            (items, 4 * items))
        print("peak resident memory of one process preparing items one after another: " + ", ".join(
            f"{p['peak_rss_mib']:.0f} MiB after {p['items']} items" for p in peaks))


if __name__ == "__main__":
    main()
