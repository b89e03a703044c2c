"""Why does an oracle view's body miss its target? The human stage alone on exact fields, once per
variant of the ``fast`` profile: the profile itself, four times the H3 steps (under-convergence?),
every body vertex queried (subsampling?), no FrankMocap-pose term (``pinit`` anchoring the pose to the
perturbed start?), no 2D keypoint term (the simulated OpenPose?), the ``release`` human schedule.
Prints SMPL Chamfer and v2v (cm, ``chore-paper``'s body alignment on the body alone) per variant.

  python reports/chore_fitter/diagnose_human.py BEHAVE_ROOT SEQUENCE [--frame F] [--workers 2]
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from chore_eval.behave import BehaveRoot
from chore_eval.common.machine import machine_line
from chore_eval.common.parallel import parallel_map
from chore_eval.fitting.config import fit_profile
from chore_eval.fitting.oracle import oracle_view, score_against_gt

VARIANTS = {
    "fast": {},
    "H3 x4 steps": {"human": {"kpt_steps": 4 * fit_profile("fast").human.kpt_steps, "early_stop": "none"}},
    "all body vertices": {"human": {"body_points": None}},
    "no pinit (FrankMocap pose term)": {"weights": {"pinit": 0.0}},
    "no j2d (keypoints)": {"weights": {"j2d": 0.0}},
    "release human schedule": {"human": dict(fit_profile("release").human.__dict__)},
}


def fit_variant(task: tuple[str, str, str, str]) -> tuple[str, dict]:
    import dataclasses

    from chore_eval.fitting.chore import fit_view, to_prediction

    root, sequence, frame, name = task
    view = oracle_view(root, sequence, frame, 1)
    config = fit_profile("fast")
    for section, changes in VARIANTS[name].items():
        config = dataclasses.replace(config, **{section: dataclasses.replace(getattr(config, section),
                                                                             **changes)})
    fit = fit_view(view.fields, view.camera, view.model, None, view.person_mask, view.obj_mask,
                   view.openpose, view.mocap_pose, view.mocap_betas, config, np.random.default_rng(0))
    scores = score_against_gt(view, to_prediction(fit, view.model.faces, None))
    h3 = fit.human.phases["H3"]
    return name, {"smpl": 100 * scores["chamfer_human"], "v2v": 100 * scores["v2v_human"],
                  "steps": fit.human.steps, "terms": {k: round(v, 4) for k, v in h3.losses.items()}}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("root", type=Path)
    parser.add_argument("sequence")
    parser.add_argument("--frame", default=None)
    parser.add_argument("--workers", type=int, default=2)
    args = parser.parse_args()
    seq = BehaveRoot(args.root).sequence(args.sequence)
    frame = args.frame or seq.frames()[0].name
    tasks = [(str(args.root), args.sequence, frame, name) for name in VARIANTS]
    print(f"{machine_line()}\n{args.sequence}/{frame}/k1, human stage only, exact fields\n")
    print("| variant | SMPL Chamfer (cm) | v2v (cm) | steps | H3 terms at the end (weighted) |")
    print("|---|---|---|---|---|")
    results = {}
    for index, outcome in parallel_map(fit_variant, tasks, workers=args.workers, desc="variants"):
        if isinstance(outcome, Exception):
            results[tasks[index][3]] = f"| {tasks[index][3]} | failed: {outcome} | | | |"
        else:
            name, r = outcome
            results[name] = f"| {name} | {r['smpl']:.2f} | {r['v2v']:.2f} | {r['steps']} | {r['terms']} |"
    for name in VARIANTS:
        print(results[name])


if __name__ == "__main__":
    main()
