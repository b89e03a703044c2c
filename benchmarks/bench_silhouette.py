"""Benchmark: soft silhouette forward + backward for a ~1 000-face template at 128² and 256².

Prints milliseconds per forward+backward for the face-culled renderer with its hand-written backward
(with and without back-face culling), against two references run in the same process on the same mesh:
the same computation without face culling (every triangle against every pixel, plain autograd:
``render_silhouette_dense``) and the exact hard mask by Open3D ray casting (forward only, no gradient).

    .venv/bin/python benchmarks/bench_silhouette.py [--repeats 5] [--threads 1]
"""

from __future__ import annotations

import argparse
import time

import numpy as np
import torch

from chore_eval.geometry.camera import kinect_color_intrinsics, project
from chore_eval.geometry.rotations import axis_angle_to_matrix
from chore_eval.render.silhouette import RenderBox, exact_mask, render_silhouette, render_silhouette_dense
from chore_eval.synth.procedural import build_template


def _time(fn, repeats: int) -> float:
    fn()  # warm-up
    start = time.perf_counter()
    for _ in range(repeats):
        fn()
    return (time.perf_counter() - start) / repeats * 1000.0


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--repeats", type=int, default=5, help="timed repetitions per case (default 5)")
    parser.add_argument("--threads", type=int, default=1, help="torch threads (default 1)")
    parser.add_argument("--category", default="monitor",
                        help="procedural template to render (default monitor, 1 004 faces)")
    parser.add_argument("--sigma", type=float, default=1.0, help="blur in render pixels (default 1)")
    args = parser.parse_args()
    torch.set_num_threads(args.threads)

    template = build_template(args.category)
    faces = template.faces
    R = axis_angle_to_matrix(np.array([0.4, 0.8, 0.2]))
    vertices = (template.vertices - template.vertices.mean(0)) @ R.T + np.array([0.1, 0.0, 2.2])
    uv = project(vertices, kinect_color_intrinsics())
    K = kinect_color_intrinsics()
    print(f"template {args.category}: {len(template.vertices)} vertices, {len(faces)} faces; "
          f"sigma {args.sigma} px; torch threads {args.threads}")
    print(f"{'res':>5} {'culled':>9} {'+backface':>10} {'dense ref':>10} {'ratio':>7} {'ray cast':>9} "
          f"{'ratio':>7}")
    for res in (128, 256):
        box = RenderBox.around((*uv.min(0), *uv.max(0)), 1.2, res)

        def step(fn, box=box, **kw):
            v = torch.tensor(vertices, dtype=torch.float32, requires_grad=True)
            fn(v, faces, K, box, sigma=args.sigma, **kw).sum().backward()

        culled = _time(lambda: step(render_silhouette), args.repeats)
        backface = _time(lambda: step(render_silhouette, cull_backfaces=True), args.repeats)
        dense = _time(lambda: step(render_silhouette_dense, chunk=32), max(1, args.repeats // 5))
        raycast = _time(lambda box=box: exact_mask(vertices, faces, K, box), args.repeats)
        print(f"{res:>4}² {culled:>7.1f}ms {backface:>8.1f}ms {dense:>8.1f}ms {dense / culled:>6.1f}x "
              f"{raycast:>7.1f}ms {raycast / culled:>6.2f}x")
    print("ratio = reference time / culled renderer time (higher is better for the renderer)")


if __name__ == "__main__":
    main()
