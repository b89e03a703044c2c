"""Does the test-time zoom put the person where the depth-aware training put it? Train views only.

Per view (Kinect 1) of the first ``--views`` train sequences: the zoom ratio r of
:func:`chore_eval.model.inputs.crop_side_at_test_time` (the release's rule: the FrankMocap mesh's vertex
mean at z0) against z0 / z of the GT mid-hip (what ``chore-prep``'s depth-aware items scale by,
:func:`chore_eval.model.variants.depth_aware_scale`) and against z0 / z of the GT vertex mean. A median
r / (z0 / z_midhip) above 1 means the network sees test persons smaller than it was trained on.

  python reports/chore_fitter/comparison/crop_ratio.py BEHAVE_ROOT [--views 40]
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
from chore_eval.model.inputs import camera_crop_side, crop_side_at_test_time
from chore_eval.model.variants import DEFAULT_Z0


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("behave_root", help="BEHAVE-format dataset with split.json")
    parser.add_argument("--views", type=int, default=40, help="train sequences to use (default 40)")
    args = parser.parse_args(argv)
    root = BehaveRoot(args.behave_root)
    train = sorted(json.loads((root.path / "split.json").read_text())["train"])[: args.views]
    ratios = []
    for name in train:
        seq = root.sequence(name)
        frame = seq.frames()[0]
        inputs = read_view_inputs(frame, 1, root.calibration(seq, 1))
        model = load_body_model("free", seq.gender)
        mocap = model.pose_arrays(inputs.pose, inputs.betas)
        body25 = model.body25(mocap.vertices, mocap.joints)
        side = crop_side_at_test_time(inputs.openpose, mocap.vertices, body25, inputs.K)
        r = side / camera_crop_side(inputs.K)
        gt = load_view_ground_truth(root, name, frame.name, 1, body="required")
        ratios.append((r * gt.body_center[2] / DEFAULT_Z0, r * gt.body_vertices.mean(0)[2] / DEFAULT_Z0))
    a = np.asarray(ratios)
    print(f"{len(a)} train views, Kinect 1")
    print(f"r / (z0 / z_midhip):      median {np.median(a[:, 0]):.3f}, quartiles "
          f"{np.quantile(a[:, 0], 0.25):.3f}-{np.quantile(a[:, 0], 0.75):.3f}")
    print(f"r / (z0 / z_vertex_mean): median {np.median(a[:, 1]):.3f}, quartiles "
          f"{np.quantile(a[:, 1], 0.25):.3f}-{np.quantile(a[:, 1], 0.75):.3f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
