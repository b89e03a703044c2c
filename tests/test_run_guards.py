"""chore-eval run never mixes runs, checks what every view needs before the first view, and a run that
predicted nothing fails."""

from __future__ import annotations

import json
import shutil

import pytest

from chore_eval.behave.predictions import prediction_paths, read_prediction
from chore_eval.cli.eval import main
from tests.fixtures.behave_tree import BOX, frame_names, write_small_behave_tree


@pytest.fixture(scope="module")
def tree(tmp_path_factory):
    return write_small_behave_tree(tmp_path_factory.mktemp("gt") / "behave")


def _run(tree, out, *extra):
    return main(["run", str(tree), "-o", str(out), "--workers", "1", "--split", "all", *extra])


def _one_error_line(capsys) -> str:
    err = capsys.readouterr().err
    lines = [line for line in err.splitlines() if line.startswith("chore-eval: error:")]
    assert len(lines) == 1, err
    return lines[0]


def test_a_folder_of_another_method_is_refused_until_overwrite(tree, tmp_path, capsys):
    out = tmp_path / "pred"
    assert _run(tree, out, "--method", "mocap") == 0
    frame = frame_names(tree, BOX)[0]
    assert read_prediction(out, BOX, frame, 1).obj is None  # mocap: human only
    capsys.readouterr()
    assert _run(tree, out, "--method", "naive") == 2
    line = _one_error_line(capsys)
    assert str(out) in line and "method mocap → naive" in line and "--overwrite" in line
    assert json.loads((out / "run.json").read_text())["method"] == "mocap"  # untouched
    assert _run(tree, out, "--method", "naive", "--overwrite") == 0
    record = json.loads((out / "run.json").read_text())
    assert record["method"] == "naive" and record["settings"]["method"] == "naive"
    assert read_prediction(out, BOX, frame, 1).obj is not None  # every view is naive's now


def test_the_same_settings_resume_and_another_seed_or_option_is_refused(tree, tmp_path, capsys):
    out = tmp_path / "pred"
    assert _run(tree, out, "--method", "naive") == 0
    path = prediction_paths(out, BOX, frame_names(tree, BOX)[0], 1)["object_pkl"]
    before = path.read_bytes()
    assert _run(tree, out, "--method", "naive", "--phosa-overwrite") == 0  # a resume flag: same settings
    assert _run(tree, out, "--method", "naive") == 0
    assert path.read_bytes() == before
    capsys.readouterr()
    assert _run(tree, out, "--method", "naive", "--seed", "3") == 2
    assert "seed 0 → 3" in _one_error_line(capsys)
    assert _run(tree, out, "--method", "naive", "--phosa-steps", "7") == 2
    assert "method_options.joint.steps" in _one_error_line(capsys)
    assert _run(tree, out, "--method", "naive", "--kinect", "2") == 2
    assert "kinect 1 → 2" in _one_error_line(capsys)


def test_predictions_without_a_run_record_are_refused(tree, tmp_path, capsys):
    out = tmp_path / "pred"
    assert _run(tree, out, "--method", "mocap") == 0
    (out / "run.json").unlink()
    capsys.readouterr()
    assert _run(tree, out, "--method", "mocap") == 2
    assert "without a run.json" in _one_error_line(capsys)


def test_a_run_that_predicted_nothing_exits_1(tree, tmp_path, capsys):
    broken = tmp_path / "behave"
    shutil.copytree(tree, broken)
    for path in broken.glob("sequences/*/*/k1.mocap.*"):
        path.unlink()
    capsys.readouterr()
    assert _run(broken, tmp_path / "pred", "--method", "mocap") == 1
    err = capsys.readouterr().err
    assert "no view was predicted" in err and "views failed" in err
    record = json.loads((tmp_path / "pred" / "run.json").read_text())
    assert record["written"] == 0 and record["failures"]


def test_an_unreadable_heuristics_table_stops_the_run_before_the_first_view(tree, tmp_path, capsys):
    table = tmp_path / "heuristics.yaml"
    table.write_text("categories: [unclosed\n")
    capsys.readouterr()
    assert _run(tree, tmp_path / "pred", "--method", "phosa", "--phosa-heuristics", str(table)) == 2
    assert str(table) in _one_error_line(capsys)
    assert not (tmp_path / "pred" / "run.json").exists()


FOREIGN_PICKLE = b"\x80\x04\x95\x10\x00\x00\x00\x00\x00\x00\x00\x8c\x02os\x94."


@pytest.mark.parametrize("content", [b"garbage", FOREIGN_PICKLE])
def test_an_unreadable_checkpoint_stops_the_run_with_one_plain_line(tree, tmp_path, capsys, content):
    checkpoint = tmp_path / "bad.pt"
    checkpoint.write_bytes(content)
    capsys.readouterr()
    assert _run(tree, tmp_path / "pred", "--method", "chore", "--chore-checkpoint", str(checkpoint)) == 2
    line = _one_error_line(capsys)
    assert str(checkpoint) in line and "weights_only" not in line and "\x1b" not in line
    assert not (tmp_path / "pred" / "run.json").exists()


def test_an_unreadable_pose_prior_stops_the_run(tree, tmp_path, capsys):
    prior = tmp_path / "prior.npz"
    prior.write_bytes(b"PK\x03\x04 not a zip")
    capsys.readouterr()
    assert _run(tree, tmp_path / "pred", "--method", "chore", "--chore-pose-prior", str(prior)) == 2
    assert str(prior) in _one_error_line(capsys)


def test_score_lists_predictions_without_ground_truth_and_fails_when_nothing_scored(tree, tmp_path, capsys):
    pred = tmp_path / "pred"
    assert _run(tree, pred, "--method", "mocap") == 0
    frame = frame_names(tree, BOX)[0]
    shutil.copytree(pred / BOX / frame, pred / BOX / "t9999.000")  # a frame the tree does not have
    shutil.copytree(pred / BOX, pred / "Date09_Sub09_unknown")  # a sequence it does not have
    out = tmp_path / "score"
    capsys.readouterr()
    assert main(["score", str(pred), "--gt", str(tree), "--split", "all", "--no-joints", "--workers", "1",
                 "--protocol", "body-only", "-o", str(out)]) == 0
    assert "2 predictions have no ground truth" in capsys.readouterr().err
    listed = json.loads((out / "score.json").read_text())["unmatched_predictions"]
    assert listed == [f"{BOX}/t9999.000", f"Date09_Sub09_unknown/ ({len(frame_names(tree, BOX)) + 1} frames)"]
    assert f"`{BOX}/t9999.000`" in (out / "report.md").read_text()
    empty = tmp_path / "empty"
    empty.mkdir()
    assert main(["score", str(empty), "--gt", str(tree), "--split", "all", "--no-joints", "--workers", "1",
                 "-o", str(tmp_path / "score-empty")]) == 1
    assert "no frame was scored" in _one_error_line(capsys)
