"""The ablation's pieces: row selection, checkpoint lookup, row a's point-cloud metric."""

import numpy as np
import pytest
import torch
import trimesh

from chore_eval.ablation import checkpoints as ckpt
from chore_eval.ablation.rows import ROWS, parse_rows
from chore_eval.geometry.rotations import axis_angle_to_matrix
from chore_eval.geometry.sampling import sample_surface
from chore_eval.metrics import Reconstruction, get_protocol, protocol_alignment, score_point_clouds


def test_rows_are_the_paper_rows_and_g_is_always_run():
    assert "".join(row.key for row in ROWS) == "abcdefg"
    assert parse_rows("ba") == ("a", "b", "g") and parse_rows("abcdefg") == tuple("abcdefg")
    assert parse_rows("a,c") == ("a", "c", "g")
    with pytest.raises(ValueError, match="expected letters among abcdefg"):
        parse_rows("ah")
    by_key = {row.key: row for row in ROWS}
    assert by_key["e"].args == ("--chore-translation-init", "body", "--chore-no-ocent")
    assert by_key["d"].args == ("--chore-rotation-init", "identity")
    assert by_key["f"].args == ("--chore-no-contact",) and "--chore-save-neural" in by_key["g"].args
    assert (by_key["b"].checkpoint, by_key["c"].checkpoint) == ("weak-perspective", "direct-perspective")


def _save(path, variant, **extra):
    path.parent.mkdir(parents=True, exist_ok=True)
    torch.save({"model": {}, "config": {}, "variant": variant, **extra}, path)


def test_checkpoint_lookup_file_run_folder_and_missing(tmp_path):
    _save(tmp_path / "depth-aware.pt", "depth-aware")
    _save(tmp_path / "weak-perspective" / "checkpoints" / "step_0000100.pt", "weak-perspective")
    _save(tmp_path / "weak-perspective" / "checkpoints" / "step_0000200.pt", "weak-perspective")
    assert ckpt.resolve(tmp_path, "depth-aware").path == tmp_path / "depth-aware.pt"
    found = ckpt.resolve(tmp_path, "weak-perspective")
    assert found.path.name == "step_0000200.pt" and len(found.digest) == 64
    missing = ckpt.resolve(tmp_path, "direct-perspective")
    assert missing.path is None and "no direct-perspective checkpoint" in missing.reason
    _save(tmp_path / "direct-perspective.pt", "weak-perspective")
    with pytest.raises(ckpt.CheckpointSetError, match="a weak-perspective checkpoint where"):
        ckpt.resolve(tmp_path, "direct-perspective")


def test_the_reference_name_wins_over_the_variant_name_and_the_default_set_is_trained_alike(tmp_path):
    from chore_eval.model.checkpoint import read_checkpoint
    from chore_eval.model.reference import ABLATION_NAMES, ALIKE_1008, FITTER_CHECKPOINT

    _save(tmp_path / "depth-aware.pt", "depth-aware")
    _save(tmp_path / "depth-aware-1008.pt", "depth-aware")
    assert ckpt.resolve(tmp_path, "depth-aware").path == tmp_path / "depth-aware-1008.pt"
    assert "weak-perspective-1008.pt" in ckpt.resolve(tmp_path, "weak-perspective").reason
    assert set(ABLATION_NAMES.values()) == {FITTER_CHECKPOINT, *ALIKE_1008}
    default = [ckpt.resolve(ckpt.default_folder(), v) for v in ckpt.ABLATION_VARIANTS]
    assert [r.path.stem for r in default] == [ABLATION_NAMES[v] for v in ckpt.ABLATION_VARIANTS]
    configs = [read_checkpoint(r.path) for r in default]
    assert len({(c.step, c.seed) for c in configs}) == 1  # same steps and seed: only the variant differs


def test_a_shorter_trained_variant_checkpoint_is_said_to_favour_g(tmp_path):
    _save(tmp_path / "depth-aware.pt", "depth-aware", step=10000)
    _save(tmp_path / "direct-perspective.pt", "direct-perspective", step=4000)
    _save(tmp_path / "weak-perspective.pt", "weak-perspective")  # records no step
    g = ckpt.resolve(tmp_path, "depth-aware")
    c = ckpt.resolve(tmp_path, "direct-perspective")
    assert (g.steps, c.steps) == (10000, 4000)
    note = ckpt.training_note(c, g)
    assert "trained 4000 steps" in note and "10000" in note and "favours g" in note
    assert ckpt.training_note(g, c) == ""  # longer than the reference: nothing to say
    assert ckpt.training_note(ckpt.resolve(tmp_path, "weak-perspective"), g) == ""
    assert ckpt.training_note(c, None) == ""


def _box(extents, center):
    mesh = trimesh.creation.box(extents=extents)
    return np.asarray(mesh.vertices) + center, np.asarray(mesh.faces)


def test_neural_points_are_moved_by_the_fits_alignment():
    body_v, body_f = _box((0.4, 1.6, 0.3), (0.0, 0.0, 2.2))
    obj_v, obj_f = _box((0.3, 0.3, 0.3), (0.4, 0.2, 2.0))
    gt = Reconstruction(body_v, body_f, object_vertices=obj_v, object_faces=obj_f)
    rng = np.random.default_rng(0)
    human, obj = sample_surface(body_v, body_f, 3000, rng)[0], sample_surface(obj_v, obj_f, 3000, rng)[0]
    # The fit and its points are one similarity away from the GT: the alignment undoes it exactly.
    R, s, t = axis_angle_to_matrix(np.array([0.2, -0.5, 0.1])), 1.2, np.array([0.3, -0.1, 0.4])

    def move(x):
        return s * x @ R.T + t

    fit = Reconstruction(move(body_v), body_f, object_vertices=move(obj_v), object_faces=obj_f)
    protocol = get_protocol("chore-paper")
    align, alignment = protocol_alignment(fit, gt, protocol)
    assert alignment == "body+object" and align.scale == pytest.approx(1 / s)
    moved = score_point_clouds(move(human), move(obj), align, gt, protocol, np.random.default_rng(1))
    exact = score_point_clouds(human, obj, protocol_alignment(gt, gt, protocol)[0], gt, protocol,
                               np.random.default_rng(1))
    assert moved["chamfer_human"] == pytest.approx(exact["chamfer_human"], rel=1e-6)
    assert moved["chamfer_object"] == pytest.approx(exact["chamfer_object"], rel=1e-6)
    assert exact["chamfer_object"] < 0.02  # two samplings of the same surface
    # points 5 cm off after the alignment: worse by centimetres; no object cloud, no object Chamfer
    shifted = score_point_clouds(obj + [0.05, 0, 0], None, protocol_alignment(gt, gt, protocol)[0],
                                 Reconstruction(obj_v, obj_f), protocol, np.random.default_rng(1))
    assert shifted["chamfer_human"] > exact["chamfer_object"] + 0.03 and np.isnan(shifted["chamfer_object"])
