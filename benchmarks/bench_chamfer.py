"""Chamfer distance on two 10 000-point sets: ours (pykdtree, one tree per set, each set queried in its
own Z-order, flat tilted sets in their principal frame; the two directions on two threads) against the
RHOBIN challenge scripts' scikit-learn ``NearestNeighbors`` KD-tree (leaf_size=1, as they call it),
against the same scikit-learn call with its default leaf size, and against two earlier implementations
of ours: scipy's cKDTree in the same scheme, queried in its tree's leaf order, one thread; and the one of
issue 20's time (plain cKDTree queries, all cores). Checks the values agree to 1e-9 and prints the
wall-time ratios, and the CPU-time ratios (this process, all threads), which a busy machine disturbs
less. Each repeat runs every variant in turn, so a change of load hits them all alike.

With ``--frames N`` it also times the per-frame scoring (Procrustes, 4 × 10 000 surface samples, two
Chamfer distances, contacts) of N in-memory frames (free body model + a box object), in one process and
through the project's process pool on all cores, and prints frames/s for both.

Run: .venv/bin/python benchmarks/bench_chamfer.py [--points 10000] [--repeats 20] [--frames 40]
"""

from __future__ import annotations

import argparse
import time

import numpy as np
from scipy.spatial import cKDTree
from sklearn.neighbors import NearestNeighbors

from chore_eval.common.machine import machine_line, peak_rss_mib
from chore_eval.common.parallel import default_workers, parallel_map
from chore_eval.metrics import Reconstruction, chamfer_distance, get_protocol, score_reconstruction


def sklearn_chamfer(x: np.ndarray, y: np.ndarray, leaf_size: int = 1) -> float:
    """The challenge scripts' bidirectional Chamfer (sum of the two mean nearest distances)."""
    x_nn = NearestNeighbors(n_neighbors=1, leaf_size=leaf_size, algorithm="kd_tree").fit(x)
    y_nn = NearestNeighbors(n_neighbors=1, leaf_size=leaf_size, algorithm="kd_tree").fit(y)
    return float(np.mean(x_nn.kneighbors(y)[0]) + np.mean(y_nn.kneighbors(x)[0]))


def previous_chamfer(x: np.ndarray, y: np.ndarray) -> float:
    """The toolkit's Chamfer at the time of issue 20: plain cKDTree queries on all cores."""
    def one_way(a: np.ndarray, b: np.ndarray) -> float:
        tree = cKDTree(b, leafsize=16, balanced_tree=False, compact_nodes=False)
        return tree.query(a, workers=-1)[0].mean()
    return float(one_way(x, y) + one_way(y, x))


def ckdtree_chamfer(x: np.ndarray, y: np.ndarray) -> float:
    """The toolkit's Chamfer before pykdtree (one thread): a cKDTree per set (leaves of 32, unbalanced),
    each set queried in its own tree's leaf order (these sets are not flat: no principal frame)."""
    x_tree, y_tree = (cKDTree(p, leafsize=32, balanced_tree=False, compact_nodes=False) for p in (x, y))
    forward = y_tree.query(x[x_tree.indices], k=1)[0].mean()
    return float(forward + x_tree.query(y[y_tree.indices], k=1)[0].mean())


def _timed(fns: dict, repeats: int) -> tuple[dict[str, np.ndarray], dict[str, np.ndarray], dict[str, float]]:
    """Wall and CPU seconds of every repeat, and the value, of each function; the functions take turns
    within every repeat, so a change in machine load hits all of them alike (the machine is shared)."""
    values = {name: fn() for name, fn in fns.items()}  # warm-up
    wall: dict[str, list[float]] = {name: [] for name in fns}
    cpu: dict[str, list[float]] = {name: [] for name in fns}
    for _ in range(repeats):
        for name, fn in fns.items():
            start, start_cpu = time.perf_counter(), time.process_time()
            fn()
            wall[name].append(time.perf_counter() - start)
            cpu[name].append(time.process_time() - start_cpu)
    return ({k: np.array(v) for k, v in wall.items()}, {k: np.array(v) for k, v in cpu.items()}, values)


def _spread(values: np.ndarray, scale: float = 1.0, unit: str = "") -> str:
    """``median [min-max]`` of ``values`` × ``scale``."""
    v = values * scale
    return f"{np.median(v):6.2f}{unit} [{v.min():.2f}-{v.max():.2f}]"


def _frames(count: int, seed: int) -> list[tuple[Reconstruction, Reconstruction, str]]:
    """(pred, GT, key) pairs: free-model bodies in random poses near a box, the prediction perturbed."""
    import torch
    import trimesh

    from chore_eval.body import load_body_model

    model = load_body_model("free", "neutral")
    rng = np.random.default_rng(seed)
    box = trimesh.creation.box(extents=[0.4, 0.3, 0.3])
    box_v, box_f = np.asarray(box.vertices), np.asarray(box.faces)
    faces = np.asarray(model.faces)
    pose = torch.as_tensor(rng.normal(0, 0.15, (2 * count, 156)))
    with torch.no_grad():
        out = model(pose=pose, betas=torch.zeros(2 * count, 10, dtype=torch.float64),
                    trans=torch.as_tensor(np.tile([0.0, 0.0, 2.5], (2 * count, 1))))
    verts = out.vertices.numpy()
    frames = []
    for i in range(count):
        obj = box_v + [0.35, 0.0, 2.5]
        gt = Reconstruction(verts[2 * i], faces, object_vertices=obj, object_faces=box_f)
        pred = Reconstruction(verts[2 * i + 1], faces, object_vertices=obj + rng.normal(0, 0.03, 3),
                              object_faces=box_f)
        frames.append((pred, gt, f"frame{i}"))
    return frames


def _score(frame: tuple[Reconstruction, Reconstruction, str]) -> float:
    pred, gt, key = frame
    protocol = get_protocol("chore-paper")
    return score_reconstruction(pred, gt, protocol, protocol.frame_rng(key))["chamfer_human"]


def bench_scoring(count: int, seed: int) -> None:
    frames = _frames(count, seed)
    start = time.perf_counter()
    serial = [_score(f) for f in frames]
    serial_s = time.perf_counter() - start
    workers = default_workers()
    start = time.perf_counter()
    pooled = [0.0] * count
    for index, value in parallel_map(_score, frames, workers=workers, disable_progress=True):
        pooled[index] = value
    pooled_s = time.perf_counter() - start
    if not np.allclose(serial, pooled, rtol=0, atol=1e-12):
        raise SystemExit("pooled scoring differs from in-process scoring")
    print(f"scoring {count} frames (free body model {frames[0][1].body_vertices.shape[0]} vertices + box, "
          "chore-paper protocol, contacts on)")
    print(f"one process                        {count / serial_s:8.2f} frames/s")
    print(f"process pool, {workers} workers            {count / pooled_s:8.2f} frames/s (pool start incl.)  "
          f"ratio {serial_s / pooled_s:5.2f}x")
    print(f"peak resident memory: this process {peak_rss_mib():.0f} MiB, largest worker "
          f"{peak_rss_mib(children=True):.0f} MiB")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--points", type=int, default=10_000, help="points per set (default 10000)")
    parser.add_argument("--repeats", type=int, default=20,
                        help="timed repetitions (default 20); median and range reported")
    parser.add_argument("--seed", type=int, default=0, help="seed of the point sets")
    parser.add_argument("--frames", type=int, default=0,
                        help="also time per-frame scoring of this many in-memory frames (default 0: skip)")
    args = parser.parse_args()

    rng = np.random.default_rng(args.seed)
    # surface-like samples: points on two slightly different spheres (metres)
    x = rng.normal(size=(args.points, 3))
    x = 0.5 * x / np.linalg.norm(x, axis=1, keepdims=True)
    y = rng.normal(size=(args.points, 3))
    y = 0.52 * y / np.linalg.norm(y, axis=1, keepdims=True) + [0.01, 0.0, 0.0]

    variants = {
        "ours": lambda: chamfer_distance(x, y),
        "ours1": lambda: chamfer_distance(x, y, workers=1),
        "ckdtree": lambda: ckdtree_chamfer(x, y),
        "previous": lambda: previous_chamfer(x, y),
        "leaf1": lambda: sklearn_chamfer(x, y, leaf_size=1),
        "leaf30": lambda: sklearn_chamfer(x, y, leaf_size=30),
    }
    wall, cpu, values = _timed(variants, args.repeats)
    ours = values["ours"]
    for name, value in values.items():
        if abs(value - ours) > 1e-9:
            raise SystemExit(f"value mismatch against {name}: {ours!r} vs {value!r}")
    print(machine_line())
    print(f"chamfer of two {args.points}-point sets = {ours:.12f} m (all variants agree to 1e-9); "
          f"median [min-max] of {args.repeats} repeats; ratios taken repeat by repeat")
    labels = {
        "ours": f"ours ({default_workers()} threads)",
        "ours1": "ours, 1 thread",
        "ckdtree": "cKDTree, leaf order, 1 thread",
        "previous": "issue-time (cKDTree, all cores)",
        "leaf1": "sklearn NearestNeighbors leaf=1",
        "leaf30": "sklearn NearestNeighbors leaf=30",
    }
    for name, label in labels.items():
        print(f"{label:<34} wall {_spread(wall[name], 1e3, ' ms')}  cpu {_spread(cpu[name], 1e3, ' ms')}")
    for name in ("ckdtree", "previous", "leaf1", "leaf30"):
        print(f"ratio {labels[name]:<34} to ours: wall {_spread(wall[name] / wall['ours'], unit='x')}  "
              f"cpu {_spread(cpu[name] / cpu['ours'], unit='x')}  1 thread: wall "
              f"{_spread(wall[name] / wall['ours1'], unit='x')}  "
              f"cpu {_spread(cpu[name] / cpu['ours1'], unit='x')}")
    if args.frames > 0:
        bench_scoring(args.frames, args.seed)


if __name__ == "__main__":
    main()
