"""Benchmark of chore-synth: frames per second (4 views each) at the default scale and at full resolution,
and the Open3D ray caster against trimesh's ray caster on the same frame and rays.

    .venv/bin/python benchmarks/bench_synth.py [--frames 4] [--full-frames 1] [--ratio-scale 0.08]

Frames are generated in-process (one worker) into a temporary folder, files included; the first frame
(model load, template build) is not timed.
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import numpy as np
import trimesh

from chore_eval.common.parallel import ExecutionOptions
from chore_eval.geometry import raycast
from chore_eval.synth import render
from chore_eval.synth.generate import FrameTask, SynthConfig, make_frame, plan_dataset, render_frame


def _tasks(out: Path, scale: float, count: int) -> list[FrameTask]:
    config = SynthConfig(out_root=out, sequences=count + 1, frames=1, image_scale=scale, seed=0,
                         execution=ExecutionOptions(workers=1))
    plan = plan_dataset(config)
    return [FrameTask(out, 0, s, plan.rigs[s.date], plan.rooms[s.date], 0, 1) for s in plan.sequences]


def frames_per_second(scale: float, count: int) -> float:
    """Frames (4 views, all files written) per second at ``scale``, one worker."""
    with tempfile.TemporaryDirectory() as tmp:
        tasks = _tasks(Path(tmp), scale, count)
        render_frame(tasks[0])  # warm-up: model load, templates
        start = time.perf_counter()
        for task in tasks[1:]:
            render_frame(task)
        return count / (time.perf_counter() - start)


def raycaster_ratio(scale: float) -> tuple[float, float, float]:
    """(Open3D seconds, trimesh seconds, mask agreement) for the first-hit cast of one view's rays."""
    with tempfile.TemporaryDirectory() as tmp:
        task = _tasks(Path(tmp), scale, 1)[0]
        data = make_frame(task)
    person, obj = data["person"], data["object"]
    R_sw, t_sw = task.rig.scene_to_world
    pv = (person["vertices"] - t_sw) @ R_sw
    ov = (obj["vertices"] - t_sw) @ R_sw
    vertices = np.concatenate([pv, ov])
    faces = np.concatenate([person["faces"], obj["faces"] + len(pv)])
    rig = task.rig
    rays = raycast.camera_rays(rig.K, rig.size, rig.cam_R[1], rig.cam_t[1]).astype(np.float64)

    frame = render.FrameScene(pv, person["faces"], np.ones((len(person["faces"]), 3)), ov, obj["faces"],
                              np.ones((len(obj["faces"]), 3)), task.room, np.array([0.0, 1.0, 0.0]))
    scene = raycast.mesh_scene([(frame.person_vertices, frame.person_faces),
                                (frame.object_vertices, frame.object_faces)])
    import open3d as o3d

    start = time.perf_counter()
    ans = scene.cast_rays(o3d.core.Tensor(rays.astype(np.float32)))
    o3d_s = time.perf_counter() - start
    o3d_hit = ans["geometry_ids"].numpy() != np.iinfo(np.uint32).max

    mesh = trimesh.Trimesh(vertices, faces, process=False)
    start = time.perf_counter()
    tri = mesh.ray.intersects_first(rays[:, :3], rays[:, 3:])
    tri_s = time.perf_counter() - start
    agreement = float(((tri >= 0) == o3d_hit).mean())
    return o3d_s, tri_s, agreement


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=4, help="timed frames at the default scale (0.25)")
    parser.add_argument("--full-frames", type=int, default=1,
                        help="timed frames at full resolution (0 skips)")
    parser.add_argument("--ratio-scale", type=float, default=0.08,
                        help="image scale of the ray-caster comparison (trimesh's caster is slow)")
    args = parser.parse_args()
    fps = frames_per_second(0.25, args.frames)
    print(f"default scale 0.25 (512x384): {fps:.2f} frames/s ({4 * fps:.1f} views/s), 1 worker")
    if args.full_frames:
        fps_full = frames_per_second(1.0, args.full_frames)
        print(f"full resolution (2048x1536): {fps_full:.3f} frames/s ({1 / fps_full:.1f} s/frame), 1 worker")
    o3d_s, tri_s, agreement = raycaster_ratio(args.ratio_scale)
    print(f"first-hit ray cast of one view at scale {args.ratio_scale}: Open3D {1000 * o3d_s:.1f} ms, "
          f"trimesh {1000 * tri_s:.1f} ms, ratio {tri_s / o3d_s:.1f}x faster; hit masks agree on "
          f"{100 * agreement:.2f}% of pixels")


if __name__ == "__main__":
    main()
