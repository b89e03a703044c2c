"""End to end: chore-eval run / score / report on the writer-built BEHAVE tree (capsule bodies, box objects).

The tree's Kinect 1 is the world frame; predictions are built from its GT so that the expected numbers
are known by hand: a perfect copy has zero pose errors, a similarity copy aligns to zero v2v with the
inverse scale, and broken or absent predictions are counted and listed, never dropped.
"""

import json
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from chore_eval.behave import BehaveRoot
from chore_eval.behave.predictions import (
    ObjectPrediction,
    PersonPrediction,
    prediction_paths,
    write_prediction,
)
from chore_eval.cli.eval import main
from chore_eval.geometry.rotations import axis_angle_to_matrix
from tests.fixtures.behave_tree import BOX, MONITOR, frame_names, gt_in_view, write_small_behave_tree


@pytest.fixture(scope="module")
def tree(tmp_path_factory):
    return write_small_behave_tree(tmp_path_factory.mktemp("gt") / "behave")


@pytest.fixture(scope="module")
def predictions(tree, tmp_path_factory):
    """Six Kinect-1 predictions, one per situation."""
    pred = tmp_path_factory.mktemp("pred")
    box_frames, mon_frames = frame_names(tree, BOX), frame_names(tree, MONITOR)
    params = {"pose": np.zeros(156), "betas": np.zeros(10), "trans": np.zeros(3)}
    # 1. perfect copy; the object as parameters only (the scorer poses the template)
    gt = gt_in_view(tree, BOX, box_frames[0])
    write_prediction(pred, BOX, box_frames[0], 1,
                     person=PersonPrediction(**params, vertices=gt["body"][0], faces=gt["body"][1]),
                     obj=ObjectPrediction(rotation=gt["R"], translation=gt["t"]))
    # 2. a similarity copy (scale 1.25, rotated, shifted) of body and object, object 5 cm off in the camera
    gt = gt_in_view(tree, BOX, box_frames[1])
    S = axis_angle_to_matrix(np.array([0.0, 0.4, 0.1]))

    def sim(x):
        return 1.25 * x @ S.T + [0.3, -0.1, 0.5]

    write_prediction(pred, BOX, box_frames[1], 1,
                     person=PersonPrediction(**params, vertices=sim(gt["body"][0]), faces=gt["body"][1]),
                     obj=ObjectPrediction(rotation=gt["R"], translation=gt["t"] + [0.0, 0.05, 0.0],
                                          vertices=sim(gt["obj"][0]), faces=gt["obj"][1]))
    # 3. unreadable
    path = prediction_paths(pred, BOX, box_frames[2], 1)["person_pkl"]
    path.parent.mkdir(parents=True)
    path.write_bytes(b"\x80\x04garbage")
    # 4. human only
    gt = gt_in_view(tree, MONITOR, mon_frames[0])
    body = PersonPrediction(vertices=gt["body"][0], faces=gt["body"][1])
    write_prediction(pred, MONITOR, mon_frames[0], 1, person=body)
    # 5. an object mesh with the wrong topology
    write_prediction(pred, MONITOR, mon_frames[1], 1, person=body,
                     obj=ObjectPrediction(vertices=gt["obj"][0][:4], faces=np.array([[0, 1, 2], [1, 2, 3]])))
    # 6. (MONITOR, third frame) missing
    return pred


@pytest.fixture(scope="module")
def scored(tree, predictions, tmp_path_factory):
    out = tmp_path_factory.mktemp("score") / "report"
    code = main(["score", str(predictions), "--gt", str(tree), "--split", "all", "--no-joints",
                 "--workers", "1", "--method", "handmade", "-o", str(out)])
    assert code == 0
    return out


def _row(df, seq, frame):
    return df[(df["sequence"] == seq) & (df["frame"] == frame)].iloc[0]


def test_every_frame_has_a_row_with_its_status(tree, scored):
    df = pd.read_csv(scored / "frames.csv")
    box, mon = frame_names(tree, BOX), frame_names(tree, MONITOR)
    assert len(df) == 6
    assert _row(df, BOX, box[0])["status"] == "scored"
    assert _row(df, BOX, box[1])["status"] == "scored"
    assert _row(df, BOX, box[2])["status"] == "unreadable"
    assert "k1.person.pkl" in _row(df, BOX, box[2])["message"]
    assert _row(df, MONITOR, mon[0])["status"] == "scored"
    assert _row(df, MONITOR, mon[1])["status"] == "failed"
    assert "template" in _row(df, MONITOR, mon[1])["message"]
    assert _row(df, MONITOR, mon[2])["status"] == "missing"
    meta = json.loads((scored / "score.json").read_text())
    assert meta["counts"]["selected"] == 6 and meta["counts"]["scored"] == 3
    assert meta["counts"]["missing"] == 1 and meta["counts"]["unreadable"] == 1
    assert meta["counts"]["failed"] == 1
    assert meta["counts"]["human_only"] == 1
    assert meta["protocol"] == "chore-paper" and meta["unit"] == "cm"


def test_hand_computed_metrics(tree, scored):
    df = pd.read_csv(scored / "frames.csv")
    box, mon = frame_names(tree, BOX), frame_names(tree, MONITOR)
    perfect = _row(df, BOX, box[0])
    assert perfect["v2v_human"] < 1e-6
    assert perfect["mssd"] < 1e-6 and perfect["mspd"] < 1e-4 and perfect["rotation_error"] < 1e-4
    assert perfect["alignment"] == "body+object"
    # independent 10 000-point samplings of the same capsule: small but non-zero
    assert 0 < perfect["chamfer_human"] < 0.03
    similar = _row(df, BOX, box[1])
    assert similar["procrustes_scale"] == pytest.approx(0.8, rel=1e-6)
    assert similar["v2v_human"] < 1e-6
    # the object mesh, not its parameters, is what MSSD measures; here its pose is the similarity copy's
    assert similar["mssd"] > 0.1
    human_only = _row(df, MONITOR, mon[0])
    assert human_only["alignment"] == "body" and bool(human_only["human_only"])
    assert np.isnan(human_only["chamfer_object"]) and human_only["v2v_human"] < 1e-6


def test_report_files(scored):
    for name in ("frames.csv", "summary.csv", "categories.csv", "score.json", "report.md", "cdf.png",
                 "categories.png", "provenance.json"):
        assert (scored / name).is_file(), name
    md = (scored / "report.md").read_text()
    assert "| Dataset | Method | SMPL (cm) | Object (cm) |" in md
    assert "| boxsmall |" in md and "| monitor |" in md
    assert "missing" in md and f"{MONITOR}/" in md and "unreadable" in md
    assert "](cdf.png)" in md and "](categories.png)" in md
    summary = pd.read_csv(scored / "summary.csv").set_index("metric")
    assert summary.loc["chamfer_human", "unit"] == "cm" and summary.loc["chamfer_human", "frames"] == 3
    assert summary.loc["mssd", "unit"] == "mm"
    assert (scored / "cdf.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_scoring_is_deterministic(tree, predictions, scored, tmp_path):
    out = tmp_path / "again"
    assert main(["score", str(predictions), "--gt", str(tree), "--split", "all", "--no-joints",
                 "--workers", "1", "--method", "handmade", "-o", str(out)]) == 0
    assert (out / "frames.csv").read_bytes() == (scored / "frames.csv").read_bytes()


def test_visibility_rule_and_test_split(tree, predictions, tmp_path):
    out = tmp_path / "vis"
    assert main(["score", str(predictions), "--gt", str(tree), "--split", "all", "--no-joints",
                 "--min-visibility", "1.01", "--workers", "1", "-o", str(out)]) == 1  # nothing scored
    df = pd.read_csv(out / "frames.csv")
    assert (df["status"] == "low_visibility").all() and (df["visibility"] <= 1.0).all()
    out = tmp_path / "test-split"
    assert main(["score", str(predictions), "--gt", str(tree), "--no-contacts",
                 "--workers", "1", "-o", str(out)]) == 0
    df = pd.read_csv(out / "frames.csv")
    assert set(df["sequence"]) == {MONITOR}
    # the capsule bodies are no body model's mesh: joints are skipped, the rest is scored, and it is said
    scored = df[df["status"] == "scored"]
    assert len(scored) == 1 and scored["message"].str.contains("joint metrics skipped").all()
    assert scored["mpjpe"].isna().all() and scored["v2v_human"].notna().all()
    assert "joint metrics skipped" in (out / "report.md").read_text()


def test_report_combines_methods_and_ablation(tree, predictions, scored, tmp_path, capsys):
    other = tmp_path / "variant-b"
    assert main(["score", str(predictions), "--gt", str(tree), "--split", "all", "--no-joints",
                 "--no-contacts", "--workers", "1", "--method", "other", "-o", str(other)]) == 0
    out = tmp_path / "compare"
    assert main(["report", str(scored), str(other), "-o", str(out)]) == 0
    md = (out / "report.md").read_text()
    assert "| behave | handmade |" in md and "| behave | other |" in md
    summary = pd.read_csv(out / "summary.csv")
    assert set(summary["method"]) == {"handmade", "other"}
    # provenance names the inputs relative to the report, so it does not depend on the checkout's path
    recorded = json.loads((out / "provenance.json").read_text())["config"]["score_dirs"]
    assert not any(Path(d).is_absolute() for d in recorded)
    assert [(out / d).resolve() for d in recorded] == [scored.resolve(), other.resolve()]
    ablation = tmp_path / "ablation"
    assert main(["report", "--ablation", str(scored), str(other), "-o", str(ablation)]) == 0
    md = (ablation / "report.md").read_text()
    assert "| Variant | SMPL (cm) | Object (cm) |" in md and "| variant-b |" in md and "| report |" in md
    assert not (ablation / "ablation.md").exists() and "no row g" in capsys.readouterr().err
    # with a reference row: ablation.md/.csv with the paired difference (the same predictions: zero)
    assert main(["report", "--ablation", str(scored), str(other), "--reference", "report", "-o",
                 str(ablation)]) == 0
    table = pd.read_csv(ablation / "ablation.csv").set_index("name")
    assert table.loc["variant-b", "smpl_diff"] == 0.0 and np.isnan(table.loc["report", "smpl_diff"])
    assert (ablation / "ablation_differences.png").is_file()
    assert json.loads((ablation / "provenance.json").read_text())["config"]["reference"] == "report"


def test_report_refuses_mixed_units(tree, predictions, scored, tmp_path, capsys):
    mm = tmp_path / "mm"
    assert main(["score", str(predictions), "--gt", str(tree), "--split", "all", "--no-joints",
                 "--no-contacts", "--protocol", "rhobin", "--workers", "1", "-o", str(mm)]) == 0
    assert json.loads((mm / "score.json").read_text())["unit"] == "mm"
    capsys.readouterr()
    assert main(["report", str(scored), str(mm), "-o", str(tmp_path / "mixed")]) == 2
    err = capsys.readouterr().err
    assert "different units" in err and err.count("\n") == 1


def test_bad_input_is_one_line_and_exit_2(tree, predictions, tmp_path, capsys):
    cases = [
        ["score", str(predictions), "--gt", str(tmp_path / "nowhere"), "-o", str(tmp_path / "a")],
        ["score", str(tmp_path / "no-preds"), "--gt", str(tree), "-o", str(tmp_path / "b")],
        ["report", str(tmp_path), "-o", str(tmp_path / "c")],
        ["score", str(predictions), "--gt", str(tree), "--format", "rhobin", "-o", str(tmp_path / "d")],
    ]
    for argv in cases:
        capsys.readouterr()
        assert main(argv) == 2, argv
        err = capsys.readouterr().err
        assert err.startswith("chore-eval: error:") and err.count("\n") == 1, err


def test_run_mocap_then_score_human_only(tree, tmp_path):
    pred = tmp_path / "mocap"
    assert main(["run", "--method", "mocap", str(tree), "-o", str(pred), "--workers", "1"]) == 0
    run = json.loads((pred / "run.json").read_text())
    assert run["written"] == 3 and run["failures"] == []
    out = tmp_path / "mocap-score"
    assert main(["score", str(pred), "--gt", str(tree), "--no-joints", "--workers", "1", "-o", str(out)]) == 0
    df = pd.read_csv(out / "frames.csv")
    assert (df["status"] == "scored").all() and df["human_only"].all()
    # the tree's mocap.ply is the GT body in the view: v2v vanishes after the body-only Procrustes
    assert (df["v2v_human"] < 1e-6).all()
    md = (out / "report.md").read_text()
    assert "– (human only)" in md and "mocap" in md and "## Object pose" not in md


def test_rhobin_results_pkl(tree, tmp_path):
    import pickle

    results = {}
    for frame in frame_names(tree, MONITOR):
        gt = gt_in_view(tree, MONITOR, frame)
        results[f"{MONITOR}/{frame}/k1"] = {"vertices": gt["body"][0].astype(np.float16),
                                            "obj_rot": gt["R"], "obj_trans": gt["t"]}
    (tmp_path / "sub").mkdir()
    (tmp_path / "sub" / "results.pkl").write_bytes(pickle.dumps(results))
    out = tmp_path / "rhobin"
    assert main(["score", str(tmp_path / "sub"), "--gt", str(tree), "--format", "rhobin",
                 "--protocol", "rhobin", "--no-joints", "--no-contacts", "--workers", "1",
                 "-o", str(out)]) == 0
    df = pd.read_csv(out / "frames.csv")
    assert (df["status"] == "scored").all() and len(df) == 3
    assert (df["mssd"] < 1e-6).all() and (df["rotation_error"] < 1e-3).all()
    assert (df["v2v_human"] < 1e-3).all()  # float16 vertices: sub-millimetre rounding
    meta = json.loads((out / "score.json").read_text())
    assert meta["object_pose_recall"]["AR"] == pytest.approx(1.0)


def test_symmetries_and_categories(tree, tmp_path):
    import pickle

    flip = axis_angle_to_matrix(np.array([0.0, 0.0, np.pi]))  # the box template is symmetric under it
    results = {}
    for frame in frame_names(tree, MONITOR):
        gt = gt_in_view(tree, MONITOR, frame)
        results[f"{MONITOR}/{frame}/k1"] = {"vertices": gt["body"][0], "obj_rot": gt["R"] @ flip,
                                            "obj_trans": gt["t"]}
    (tmp_path / "results.pkl").write_bytes(pickle.dumps(results))
    symmetries = {"monitor": [{"R": flip.ravel().tolist(), "t": [0, 0, 0]}]}
    (tmp_path / "sym.json").write_text(json.dumps(symmetries))
    common = ["score", str(tmp_path / "results.pkl"), "--gt", str(tree), "--format", "rhobin",
              "--split", "all", "--categories", "monitor", "--no-joints", "--no-contacts", "--workers", "1"]
    assert main([*common, "-o", str(tmp_path / "plain")]) == 0
    assert main([*common, "--symmetries", str(tmp_path / "sym.json"), "-o", str(tmp_path / "sym")]) == 0
    plain, sym = (pd.read_csv(tmp_path / name / "frames.csv") for name in ("plain", "sym"))
    assert set(plain["sequence"]) == {MONITOR} and len(plain) == 3
    assert (plain["rotation_error"] > 179).all() and (plain["mssd"] > 0.05).all()
    assert (sym["rotation_error"] < 1e-3).all() and (sym["mssd"] < 1e-6).all()


def test_object_scale_follows_each_format(tree, tmp_path):
    """s ≠ 1: the layout poses s·R·v + t, a results.pkl (R·v + t)·s as the challenge's evaluator does."""
    import pickle

    s = 1.1
    template = BehaveRoot(tree).template("monitor")
    expected_mssd = (s - 1) * np.linalg.norm(template.vertices - template.center, axis=1).max()
    results, layout = {}, tmp_path / "layout"
    for frame in frame_names(tree, MONITOR):
        gt = gt_in_view(tree, MONITOR, frame)
        results[f"{MONITOR}/{frame}/k1"] = {"vertices": gt["body"][0], "obj_rot": gt["R"],
                                            "obj_trans": gt["t"] / s, "obj_scale": s}
        write_prediction(layout, MONITOR, frame, 1,
                         person=PersonPrediction(vertices=gt["body"][0], faces=gt["body"][1]),
                         obj=ObjectPrediction(rotation=gt["R"], translation=gt["t"], scale=s))
    (tmp_path / "results.pkl").write_bytes(pickle.dumps(results))
    common = ["--gt", str(tree), "--split", "all", "--categories", "monitor", "--no-joints", "--no-contacts",
              "--workers", "1"]
    assert main(["score", str(tmp_path / "results.pkl"), "--format", "rhobin", *common,
                 "-o", str(tmp_path / "rhobin")]) == 0
    assert main(["score", str(layout), *common, "-o", str(tmp_path / "scored_layout")]) == 0
    for name in ("rhobin", "scored_layout"):
        df = pd.read_csv(tmp_path / name / "frames.csv")
        assert (df["status"] == "scored").all() and len(df) == 3
        # Both put the object centre on the GT's: only the (s − 1) growth about it remains.
        np.testing.assert_allclose(df["mssd"], expected_mssd, rtol=1e-6)
        assert (df["rotation_error"] < 1e-3).all()
