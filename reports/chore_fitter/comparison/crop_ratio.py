"""Does the test-time zoom put the person where the depth-aware training put it? Train views only.

Per view (Kinect 1) of the first ``--views`` train sequences, the zoom ratio r of
:func:`chore_eval.model.inputs.crop_side_at_test_time` divided by the training scale z0 / z of the GT
mid-hip (what ``chore-prep``'s depth-aware items scale by,
:func:`chore_eval.model.variants.depth_aware_scale`).
A median above 1 means the network sees test persons smaller than it was trained on. Rows:

- ``release`` / ``mid-hip``: the crop rule as a run uses it (simulated OpenPose, simulated FrankMocap
  mesh), the release's (the mesh's vertex mean at z0) and the ``mid-hip`` rule (the MidHip at the depth
  where the body's joints fit the detected box);
- ``… GT body``: the GT mesh in place of FrankMocap's (removes the simulated pose and shape error);
- ``… GT body, exact keypoints``: also the GT BODY_25 joints projected exactly in place of OpenPose's
  (the same confident joints; removes the pixel noise), so what is left is the anchor and perspective
  (the person off the optical axis, depth spread over the body);
- ``release vs GT vertex mean``: the release's rule against z0 / z of the GT vertex mean.

Also: how far the GT vertex mean lies in front of the GT mid-hip, and on which views the
width-versus-height choice of the release (widths only when both boxes are wide) differs from the
``mid-hip`` rule's (the detected box's longer side).

  python reports/chore_fitter/comparison/crop_ratio.py BEHAVE_ROOT [--views 40] [--split train]
"""

from __future__ import annotations

import argparse
import json
import sys

import numpy as np

from chore_eval.behave import BehaveRoot
from chore_eval.behave.groundtruth import load_view_ground_truth
from chore_eval.behave.views import read_view_inputs
from chore_eval.body import load_body_model
from chore_eval.geometry.camera import project
from chore_eval.model.inputs import camera_crop_side, crop_anchor_point, crop_side_at_test_time
from chore_eval.model.variants import DEFAULT_Z0

ROWS = ("release (vertex mean at z0)", "mid-hip (solved depth)", "release, GT body", "mid-hip, GT body",
        "release, GT body, exact keypoints", "mid-hip, GT body, exact keypoints", "release vs GT vertex mean")


def _box(points: np.ndarray) -> np.ndarray:
    return np.ptp(points, axis=0)


def view_ratios(root: BehaveRoot, name: str) -> tuple[np.ndarray, float, bool]:
    """(len(ROWS),) ratios r / (z0 / z) of one sequence's first frame, Kinect 1; the GT vertex mean's
    depth in front of the mid-hip (m); whether the two width-versus-height rules disagree."""
    seq = root.sequence(name)
    frame = seq.frames()[0]
    inputs = read_view_inputs(frame, 1, root.calibration(seq, 1))
    K = inputs.K
    model = load_body_model("free", seq.gender)
    mocap = model.pose_arrays(inputs.pose, inputs.betas)
    mocap_b25 = model.body25(mocap.vertices, mocap.joints)
    gt = load_view_ground_truth(root, name, frame.name, 1, body="required")
    gt_b25 = np.asarray(gt.body_model.body25(gt.body_vertices, gt.joints), dtype=np.float64)
    exact = np.concatenate([project(gt_b25, K), (inputs.openpose[:, 2:] > 0.3).astype(np.float64)], axis=1)
    base = camera_crop_side(K)

    def r(openpose, vertices, body25, anchor):
        return crop_side_at_test_time(openpose, vertices, body25, K, anchor=anchor) / base

    to_midhip = gt.body_center[2] / DEFAULT_Z0  # 1 / training scale
    z_mean = gt.body_vertices.mean(axis=0)[2]
    row = [r(inputs.openpose, mocap.vertices, mocap_b25, "vertex-mean") * to_midhip,
           r(inputs.openpose, mocap.vertices, mocap_b25, "mid-hip") * to_midhip,
           r(inputs.openpose, gt.body_vertices, gt_b25, "vertex-mean") * to_midhip,
           r(inputs.openpose, gt.body_vertices, gt_b25, "mid-hip") * to_midhip,
           r(exact, gt.body_vertices, gt_b25, "vertex-mean") * to_midhip,
           r(exact, gt.body_vertices, gt_b25, "mid-hip") * to_midhip,
           r(inputs.openpose, mocap.vertices, mocap_b25, "vertex-mean") * z_mean / DEFAULT_Z0]
    confident = inputs.openpose[:, 2] > 0.3
    det = _box(inputs.openpose[confident, :2])
    anchor = crop_anchor_point("mid-hip", mocap.vertices, mocap_b25)
    proj = _box(project(mocap_b25[confident] - anchor + [0.0, 0.0, DEFAULT_Z0], K))
    rules_differ = bool((det[0] >= det[1]) != (det[0] >= det[1] and proj[0] >= proj[1]))
    return np.asarray(row), float(gt.body_center[2] - z_mean), rules_differ


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("behave_root", help="BEHAVE-format dataset with split.json")
    parser.add_argument("--views", type=int, default=40, help="sequences to use, the first in sorted order "
                        "(default 40; 0: all)")
    parser.add_argument("--split", default="train", help="split.json list to read (default train; "
                        "/work/data/trainval40 lists its train views as test)")
    args = parser.parse_args(argv)
    root = BehaveRoot(args.behave_root)
    train = sorted(json.loads((root.path / "split.json").read_text())[args.split])[: args.views or None]
    results = [view_ratios(root, name) for name in train]
    ratios = np.stack([res[0] for res in results])
    offsets = np.array([res[1] for res in results])
    print(f"{len(train)} views of split {args.split}, Kinect 1; r / (z0 / z_midhip) unless said otherwise")
    for name, column in zip(ROWS, ratios.T, strict=True):
        q1, med, q3 = np.quantile(column, [0.25, 0.5, 0.75])
        print(f"  {name:36s} median {med:.3f}, quartiles {q1:.3f}-{q3:.3f}, mean {column.mean():.3f}")
    q1, med, q3 = np.quantile(offsets * 100, [0.25, 0.5, 0.75])
    print(f"GT vertex mean in front of the mid-hip: median {med:.1f} cm, quartiles {q1:.1f}-{q3:.1f}")
    differ = [name for name, res in zip(train, results, strict=True) if res[2]]
    print(f"the release's width/height choice differs from the detected box's longer side on "
          f"{len(differ)} views: {', '.join(differ) or '-'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
