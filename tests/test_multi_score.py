"""score_methods: several prediction folders scored in one pass give each folder's rows of score_dataset,
bit for bit (``frames.csv`` byte for byte), whatever their statuses; mixed configurations are refused.

On the writer-built tree (capsule bodies, box objects): three hand-made folders whose frames take
different branches of the metrics (body+object, human only, broken, missing) and one frame whose GT is
broken; the chore-paper protocol and rhobin with a visibility rule that sends frames to the human track.
On the synthetic tree (free body model, joints, contacts): the naive and mocap methods' own runs.
"""

from dataclasses import replace
from pathlib import Path

import cv2
import numpy as np
import pytest

from chore_eval.behave import BehaveRoot
from chore_eval.behave.predictions import (
    ObjectPrediction,
    PersonPrediction,
    prediction_paths,
    write_prediction,
)
from chore_eval.cli.eval import main as eval_main
from chore_eval.common.parallel import ExecutionOptions
from chore_eval.evaluation.report import write_score_dir
from chore_eval.evaluation.scoring import ScoreConfig, score_dataset, score_methods
from chore_eval.geometry.rotations import axis_angle_to_matrix
from chore_eval.metrics import get_protocol
from chore_eval.metrics.sharing import SharedGroundTruth
from tests.fixtures.behave_tree import BOX, MONITOR, frame_names, gt_in_view, write_small_behave_tree

ONE = ExecutionOptions(workers=1)


def _similar(x: np.ndarray, scale: float, turn: float) -> np.ndarray:
    return scale * x @ axis_angle_to_matrix(np.array([0.0, turn, 0.1])).T + [0.3, -0.1, 0.5]


def _write_folder(tree: Path, out: Path, variant: int) -> Path:
    """Predictions of every frame of the tree, one situation per frame chosen by ``variant``."""
    params = {"pose": np.zeros(156), "betas": np.zeros(10), "trans": np.zeros(3)}
    frames = [(seq, f) for seq in (BOX, MONITOR) for f in frame_names(tree, seq)]
    for index, (seq, frame) in enumerate(frames):
        gt = gt_in_view(tree, seq, frame)
        kind = (index + variant) % 5
        body = PersonPrediction(**params, vertices=_similar(gt["body"][0], 1.0 + 0.1 * variant, 0.2 * index),
                                faces=gt["body"][1])
        if kind == 0:  # body and object meshes, the object a little off
            write_prediction(out, seq, frame, 1, person=body,
                             obj=ObjectPrediction(rotation=gt["R"], translation=gt["t"] + [0.0, 0.02, 0.0],
                                                  vertices=_similar(gt["obj"][0], 1.0 + 0.1 * variant,
                                                                    0.2 * index), faces=gt["obj"][1]))
        elif kind == 1:  # the object as parameters only
            write_prediction(out, seq, frame, 1, person=body,
                             obj=ObjectPrediction(rotation=gt["R"], translation=gt["t"] + 0.01 * variant))
        elif kind == 2:  # human only
            write_prediction(out, seq, frame, 1, person=body)
        elif kind == 3:  # unreadable
            path = prediction_paths(out, seq, frame, 1)["person_pkl"]
            path.parent.mkdir(parents=True, exist_ok=True)
            path.write_bytes(b"\x80\x04garbage")
        # kind 4: missing
    return out


@pytest.fixture(scope="module")
def tree(tmp_path_factory) -> Path:
    return write_small_behave_tree(tmp_path_factory.mktemp("gt") / "behave")


@pytest.fixture(scope="module")
def folders(tree, tmp_path_factory) -> dict[str, Path]:
    """Three folders; then the tree's GT is changed under them: the last frame's body file broken
    (gt_error for every method), the first frame's full object mask removed (visibility unknown) and the
    second one's visible object mask emptied (visibility 0)."""
    out = {f"m{variant}": _write_folder(tree, tmp_path_factory.mktemp(f"pred{variant}"), variant)
           for variant in range(3)}
    last = BehaveRoot(tree).sequence(MONITOR).frame(frame_names(tree, MONITOR)[-1])
    last.person_fit_paths()[1].write_text("not a mesh")
    first, second = (BehaveRoot(tree).sequence(BOX).frame(name) for name in frame_names(tree, BOX)[:2])
    first.view_file("obj_full", 1).unlink()
    visible = second.view_file("obj_mask", 1)
    cv2.imwrite(str(visible), np.zeros_like(cv2.imread(str(visible))))
    return out


def _configs(tree: Path, folders: dict[str, Path], **fields) -> list[ScoreConfig]:
    return [ScoreConfig(gt_root=str(tree), pred_root=str(path), method=name, split="all", joints=False,
                        **fields) for name, path in folders.items()]


def _exact_rows(scores) -> list[list[str]]:
    """Each row's values by ``repr`` (a float's repr round-trips: equal reprs, equal bits)."""
    return [[repr(v) for v in s.to_row().values()] for s in scores]


@pytest.mark.parametrize("protocol", ["chore-paper", "rhobin"])
def test_one_pass_gives_each_methods_rows_bit_for_bit(tree, folders, protocol):
    configs = _configs(tree, folders, protocol=get_protocol(protocol))
    together = score_methods(configs, ONE, progress=False)
    assert list(together) == list(folders)
    statuses = set()
    for config in configs:
        alone = score_dataset(config, ONE, progress=False)
        assert _exact_rows(together[config.method]) == _exact_rows(alone)
        statuses |= {s.status for s in alone}
    excluded = {"human_track"} if protocol == "rhobin" else {"no_full_mask", "low_visibility"}
    assert {"scored", "missing", "unreadable", "gt_error"} | excluded <= statuses


def test_frames_csv_byte_for_byte(tree, folders, tmp_path):
    configs = _configs(tree, folders)
    together = score_methods(configs, ExecutionOptions(workers=2), progress=False)  # through the pool
    for config in configs:
        alone = score_dataset(config, ONE, progress=False)
        write_score_dir(tmp_path / "one-pass" / config.method, together[config.method], config, "writer tree")
        write_score_dir(tmp_path / "alone" / config.method, alone, config, "writer tree")
        one_pass = (tmp_path / "one-pass" / config.method / "frames.csv").read_bytes()
        assert one_pass == (tmp_path / "alone" / config.method / "frames.csv").read_bytes()


def test_the_gt_draws_are_shared_and_restore_the_generator(tree, folders):
    from chore_eval.behave.groundtruth import load_ground_truth
    from chore_eval.behave.layout import shared_root

    gt = load_ground_truth(shared_root(str(tree)), BOX, frame_names(tree, BOX)[0], 1, joints=False).recon
    shared = SharedGroundTruth(gt)
    first, second = np.random.default_rng(5), np.random.default_rng(5)
    drawn = shared.surface("body", 500, first)
    assert shared.surface("body", 500, second) is drawn and shared.hits == 1
    assert first.random() == second.random()  # the kept draw left the generator where drawing does
    assert shared.surface("body", 500, second) is not drawn and shared.draws == 2  # another state


def _fixed_scorer(recon, gt, protocol, rng, task, config):
    return {"alignment": "none", "mpjpe": 1.5, "points": len(recon.body_vertices)}


def test_a_metric_step_of_its_own_is_used_as_given(tree, folders):
    config = _configs(tree, folders)[0]
    scores = score_dataset(config, ONE, progress=False, scorer=_fixed_scorer)
    scored = [s for s in scores if s.status == "scored"]
    assert scored and all(s.metrics["mpjpe"] == 1.5 and s.alignment == "none" and s.extra["points"] > 0
                          for s in scored)


@pytest.mark.parametrize("field, value", [("gt_root", "elsewhere"), ("protocol", get_protocol("rhobin")),
                                          ("min_visibility", 0.5), ("split", "test"), ("kinect", 2)])
def test_mixed_configurations_are_refused(tree, folders, field, value):
    configs = _configs(tree, folders)
    configs[1] = replace(configs[1], **{field: value})
    with pytest.raises(ValueError, match=field):
        score_methods(configs, ONE, progress=False)


def test_duplicate_methods_and_results_pkl_are_refused(tree, folders):
    configs = _configs(tree, folders)
    with pytest.raises(ValueError, match="one configuration per method"):
        score_methods([configs[0], configs[0]], ONE, progress=False)
    with pytest.raises(ValueError, match="results.pkl"):
        score_methods([configs[0], replace(configs[1], prediction_format="rhobin")], ONE, progress=False)
    with pytest.raises(ValueError, match="at least one"):
        score_methods([], ONE, progress=False)


@pytest.mark.slow
def test_methods_runs_on_the_synthetic_tree(synth_root, tmp_path):
    configs = []
    for method in ("naive", "mocap"):
        assert eval_main(["run", "--method", method, str(synth_root), "-o", str(tmp_path / method),
                          "--split", "all", "--workers", "1"]) == 0
        configs.append(ScoreConfig(gt_root=str(synth_root), pred_root=str(tmp_path / method), method=method,
                                   split="all"))
    together = score_methods(configs, ONE, progress=False)
    for config in configs:
        alone = score_dataset(config, ONE, progress=False)
        assert _exact_rows(together[config.method]) == _exact_rows(alone)
        assert any(s.status == "scored" for s in alone)
