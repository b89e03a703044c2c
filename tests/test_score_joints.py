"""Joint metrics end to end with the free body model: GT person fits replaced by posed free-model meshes."""

import numpy as np
import pandas as pd
import pytest
import torch

from chore_eval.behave import BehaveRoot, read_person_fit
from chore_eval.behave import writer as bw
from chore_eval.behave.predictions import PersonPrediction, write_prediction
from chore_eval.body import load_body_model, smplh_to_smpl_pose
from chore_eval.cli.eval import main
from tests.fixtures.behave_tree import write_small_behave_tree

MONITOR = "Date03_Sub06_monitor"  # test split, female; Kinect 1 is the world frame in this tree


@pytest.mark.slow
def test_joint_metrics_and_mocap_json(tmp_path):
    root = write_small_behave_tree(tmp_path / "gt")
    model = load_body_model("free", "female")
    frames = BehaveRoot(root).sequence(MONITOR).frames()
    fits = []
    for frame in frames:
        fit = read_person_fit(frame.person_fit_paths()[0])
        fit["pose"][:3] = 0.0
        with torch.no_grad():
            out = model(pose=torch.as_tensor(fit["pose"][None]), betas=torch.as_tensor(fit["betas"][None]),
                        trans=torch.as_tensor(fit["trans"][None]))
        bw.write_person_fit(frame.path, fit["pose"], fit["betas"], fit["trans"], out.vertices[0].numpy(),
                            model.faces)
        fits.append(fit)
        frame.view_file("mocap_ply", 1).unlink()  # the mocap method must pose mocap.json instead

    pred = tmp_path / "pred"
    write_prediction(pred, MONITOR, frames[0].name, 1, person=PersonPrediction(**fits[0]))  # exact
    turned = {**fits[1], "pose": fits[1]["pose"].copy()}
    turned["pose"][:3] = [0.0, 0.5, 0.0]  # the whole body turned 0.5 rad about the root
    write_prediction(pred, MONITOR, frames[1].name, 1, person=PersonPrediction(**turned))
    write_prediction(pred, MONITOR, frames[2].name, 1,  # SMPL layout (72)
                     person=PersonPrediction(**{**fits[2], "pose": smplh_to_smpl_pose(fits[2]["pose"])}))
    out = tmp_path / "score"
    assert main(["score", str(pred), "--gt", str(root), "--min-visibility", "0", "--no-contacts",
                 "--workers", "1", "-o", str(out)]) == 0
    df = pd.read_csv(out / "frames.csv").set_index("frame")
    assert (df["status"] == "scored").all()
    exact, rotated, smpl = (df.loc[f.name] for f in frames)
    assert exact["mpjpe"] < 1e-6 and exact["pa_mpjpe"] < 1e-6
    assert exact["pck"] == 1.0 and exact["auc"] == pytest.approx(1.0) and exact["v2v_human"] < 1e-6
    assert rotated["mpjpe"] > 0.02 and rotated["pa_mpjpe"] < 1e-6
    assert smpl["pa_mpjpe"] < 0.05  # hands dropped by the 72-value layout; body joints unchanged
    md = (out / "report.md").read_text()
    assert "MPJPE (mm)" in md

    mocap = tmp_path / "mocap"
    assert main(["run", "--method", "mocap", str(root), "-o", str(mocap), "--workers", "1"]) == 0
    out = tmp_path / "mocap-score"
    assert main(["score", str(mocap), "--gt", str(root), "--min-visibility", "0", "--no-contacts",
                 "--workers", "1", "-o", str(out)]) == 0
    df = pd.read_csv(out / "frames.csv")
    assert (df["status"] == "scored").all() and df["human_only"].all()
    assert np.isfinite(df["mpjpe"]).all() and np.isfinite(df["chamfer_human"]).all()
