"""Why does an oracle view's body miss its target? The human stage alone on exact fields, once per
variant of the ``fast`` profile: the profile itself, four times the H3 steps (under-convergence?),
every body vertex queried (subsampling?), no FrankMocap-pose term (``pinit`` anchoring the pose to the
perturbed start?), no 2D keypoint term (the simulated OpenPose?), the ``release`` human schedule, no
part term (what the oracle's part field adds), exact keypoints (the GT BODY_25 joints projected, with
the simulated confidences: the keypoint noise alone), the GT start (the fit starts at the GT pose and
shape, ``pinit`` still anchored at FrankMocap's pose: does the objective keep the GT, or is its
minimum elsewhere?), and the ``release`` profile's human stage (its schedule, every vertex, its quirks
and its neural initialisation: do the ``fast`` cuts limit the body?). Prints SMPL Chamfer and v2v
(cm, ``chore-paper``'s body alignment on the body alone), the H3 terms at the end and their total per
variant: a GT start ending at a lower total than ``fast`` means ``fast`` stops in a worse local
minimum; a GT start drifting away means the objective's minimum is not the GT.

  python reports/chore_fitter/diagnose_human.py BEHAVE_ROOT SEQUENCE [--frame F] [--workers 2]
      [--variants 1,4,8]
"""

from __future__ import annotations

import argparse
import dataclasses
from pathlib import Path

import numpy as np
import torch

from chore_eval.behave import BehaveRoot
from chore_eval.common.machine import machine_line
from chore_eval.common.parallel import parallel_map
from chore_eval.fitting.fit_config import fit_profile
from chore_eval.fitting.fit_frame import map_back
from chore_eval.fitting.oracle import oracle_view, score_against_gt
from chore_eval.geometry.camera import project

VARIANTS = {
    "fast": {},
    "H3 x4 steps": {"human": {"kpt_steps": 4 * fit_profile("fast").human.kpt_steps, "early_stop": "none"}},
    "all body vertices": {"human": {"body_points": None}},
    "no pinit (FrankMocap pose term)": {"weights": {"pinit": 0.0}},
    "no j2d (keypoints)": {"weights": {"j2d": 0.0}},
    "release human schedule": {"human": dict(fit_profile("release").human.__dict__)},
    "no part term": {"weights": {"part": 0.0}},
    "exact keypoints (GT joints projected)": {},
    "GT start (pinit at FrankMocap)": {},
    "release profile (human stage)": {},
}


def gt_body(root: str, sequence: str, frame: str):
    """(pose, betas, vertices, joints) of the view's GT body in the real camera frame (Kinect 1, whose
    colour frame is BEHAVE's world frame)."""
    from chore_eval.behave.groundtruth import load_view_ground_truth

    gt = load_view_ground_truth(BehaveRoot(root), sequence, frame, 1, body="required")
    fit = gt.person_fit
    posed = gt.body_model.pose_arrays(fit["pose"], fit["betas"], fit["trans"])
    return np.asarray(fit["pose"]), np.asarray(fit["betas"]), posed.vertices, posed.joints


def human_only(view, config, openpose: np.ndarray, rng: np.random.Generator, start_pose=None):
    """The fitter's start and human stage on an oracle view, from ``start_pose`` ((pose, betas)) instead of
    FrankMocap's when given; ``pinit`` stays anchored at FrankMocap's pose either way."""
    from chore_eval.fitting.human import fit_human
    from chore_eval.fitting.start import body_center_target, field_estimates, human_init
    from chore_eval.fitting.view import ViewFit

    estimates = field_estimates(view.fields, view.camera, view.person_mask, view.obj_mask, rng, config)
    center = body_center_target(estimates, view.camera)
    origin = config.quirks.origin_at_center
    init = human_init(view.model, view.mocap_pose, view.mocap_betas, center, origin)
    if start_pose is not None:
        init = dataclasses.replace(human_init(view.model, *start_pose, center, origin), pose0=init.pose0)
    human = fit_human(view.fields, view.camera, view.model, init, openpose, config, rng, float(center[2]))
    return ViewFit(human=human, obj=None, camera=view.camera, t_fix=map_back(view.camera, human.body_center),
                   estimates=estimates, human_init=init, object_init=None, config=config, timings={},
                   queries={})


def terms_at_gt(root: str, sequence: str, frame: str) -> str:
    """The ``fast`` profile's weighted H3 terms at the GT body itself (its vertex subset, exact fields,
    the view's keypoints), and the body joints whose FrankMocap angle is farthest from the GT's."""
    from chore_eval.body.skeleton import SMPL_BODY_NAMES
    from chore_eval.fitting.energy import clamped_udf, keypoint_term, part_term, pose_init_term
    from chore_eval.fitting.fit_frame import project_uv
    from chore_eval.fitting.human import stratified_vertices, vertex_areas
    from chore_eval.fitting.oracle import fit_frame_points
    from chore_eval.fitting.start import human_init

    view = oracle_view(root, sequence, frame, 1)
    config = fit_profile("fast")
    w, h = config.weights, config.human
    pose, betas, vertices, joints = gt_body(root, sequence, frame)
    theta0 = human_init(view.model, view.mocap_pose, view.mocap_betas, np.zeros(3)).pose0
    theta = human_init(view.model, pose, betas, np.zeros(3)).pose0
    labels = np.asarray(view.model.part_labels)
    subset = stratified_vertices(labels, vertex_areas(view.model.template, view.model.faces), h.body_points,
                                 h.min_points_per_part, np.random.default_rng(0))
    at = torch.as_tensor(view.fields.human_vertices[subset], dtype=torch.float32)
    f = view.fields(at, ("udf", "parts"))
    keypoints = fit_frame_points(view.camera, view.model.body25(vertices, joints), view.shift)
    uv = project_uv(view.camera, torch.as_tensor(keypoints, dtype=torch.float32))
    terms = {
        "df_h": w.df_h * float(clamped_udf(f.udf_human, h.udf_clamp)),
        "part": w.part * float(part_term(f.part_logits, torch.as_tensor(labels[subset]),
                                         h.part_reference_vertices)),
        "pinit": w.pinit * float(pose_init_term(torch.as_tensor(theta), torch.as_tensor(theta0))),
        "j2d": w.j2d * float(keypoint_term(uv, torch.as_tensor(view.openpose, dtype=torch.float32),
                                           view.camera.crop_side, h.kp_min_conf, h.j2d_reference)),
    }
    per_joint = np.linalg.norm((theta - theta0).reshape(-1, 3), axis=1)
    worst = np.argsort(-per_joint)[:4]
    joints_text = ", ".join(f"{SMPL_BODY_NAMES[i + 1]} {per_joint[i]:.2f}" for i in worst)
    listed = ", ".join(f"{k!r}: {v:.4f}" for k, v in terms.items())
    return (f"At the GT body (smplz ~ 0): {{{listed}}}, total "
            f"{sum(terms.values()):.2f}; Σ(θ_GT − θ_FrankMocap)² = {float((per_joint ** 2).sum()):.2f} rad² "
            f"over the 21 body joints, largest |Δθ| (rad): {joints_text}.")


def fit_variant(task: tuple[str, str, str, str]) -> tuple[str, dict]:
    from chore_eval.fitting.view import to_prediction

    root, sequence, frame, name = task
    view = oracle_view(root, sequence, frame, 1)
    config = fit_profile("release" if name.startswith("release profile") else "fast")
    for section, changes in VARIANTS[name].items():
        config = dataclasses.replace(config, **{section: dataclasses.replace(getattr(config, section),
                                                                             **changes)})
    openpose, start = view.openpose, None
    if name.startswith("exact keypoints") or name.startswith("GT start"):
        pose, betas, vertices, joints = gt_body(root, sequence, frame)
        if name.startswith("exact keypoints"):
            uv = project(view.model.body25(vertices, joints), view.camera.K)
            openpose = np.concatenate([uv, view.openpose[:, 2:3]], axis=1)
        else:
            start = (pose, betas)
    fit = human_only(view, config, openpose, np.random.default_rng(0), start)
    scores = score_against_gt(view, to_prediction(fit, view.model.faces, None))
    h3 = fit.human.phases["H3"]
    return name, {"smpl": 100 * scores["chamfer_human"], "v2v": 100 * scores["v2v_human"],
                  "steps": fit.human.steps, "terms": {k: round(v, 4) for k, v in h3.losses.items()},
                  "total": sum(h3.losses.values())}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("root", type=Path)
    parser.add_argument("sequence")
    parser.add_argument("--frame", default=None)
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--variants", default=None,
                        help="comma-separated numbers (1-based, in the order above) of the variants to run "
                             f"(default all {len(VARIANTS)})")
    args = parser.parse_args()
    names = list(VARIANTS)
    if args.variants:
        try:
            names = [list(VARIANTS)[int(i) - 1] for i in args.variants.split(",")]
        except (ValueError, IndexError):
            parser.error(f"--variants {args.variants}: give numbers 1..{len(VARIANTS)}")
    seq = BehaveRoot(args.root).sequence(args.sequence)
    frame = args.frame or seq.frames()[0].name
    tasks = [(str(args.root), args.sequence, frame, name) for name in names]
    print(f"{machine_line()}\n{args.sequence}/{frame}/k1, human stage only, exact fields\n")
    print("| variant | SMPL Chamfer (cm) | v2v (cm) | steps | H3 terms at the end (weighted) | total |")
    print("|---|---|---|---|---|---|")
    results = {}
    for index, outcome in parallel_map(fit_variant, tasks, workers=args.workers, desc="variants"):
        if isinstance(outcome, Exception):
            results[tasks[index][3]] = f"| {tasks[index][3]} | failed: {outcome} | | | | |"
        else:
            name, r = outcome
            results[name] = (f"| {name} | {r['smpl']:.2f} | {r['v2v']:.2f} | {r['steps']} | {r['terms']} | "
                             f"{r['total']:.2f} |")
    for name in names:
        print(results[name])
    print(f"\n{terms_at_gt(str(args.root), args.sequence, frame)}")


if __name__ == "__main__":
    main()
