"""The prediction layout writer/reader and the RHOBIN results.pkl reader."""

import pickle

import numpy as np
import pytest
import trimesh

from chore_eval.behave import BehaveFormatError
from chore_eval.behave.predictions import (
    ObjectPrediction,
    PersonPrediction,
    Prediction,
    PredictionMissingError,
    prediction_paths,
    read_prediction,
    read_rhobin_results,
    write_prediction,
)
from chore_eval.geometry.rotations import axis_angle_to_matrix

SEQ, FRAME = "Date03_Sub03_boxlong", "t0003.000"


def _mesh():
    box = trimesh.creation.box(extents=[0.3, 0.2, 0.1])
    return np.asarray(box.vertices) + [0.1, 0.2, 2.0], np.asarray(box.faces)


def test_round_trip_person_and_object(tmp_path):
    v, f = _mesh()
    R = axis_angle_to_matrix(np.array([0.1, -0.2, 0.3]))
    person = {"pose": np.linspace(0, 1, 156), "betas": np.arange(10.0), "trans": [0.1, 0.2, 2.5],
              "vertices": v, "faces": f}
    obj = {"rotation": R, "translation": [0.3, 0.0, 2.2], "scale": 1.1, "vertices": v * 2, "faces": f}
    written = write_prediction(tmp_path, SEQ, FRAME, 1, person=PersonPrediction(**person),
                               obj=ObjectPrediction(**obj))
    paths = prediction_paths(tmp_path, SEQ, FRAME, 1)
    assert sorted(written) == sorted(paths.values())
    assert paths["person_pkl"] == tmp_path / SEQ / FRAME / "k1.person.pkl"
    assert paths["object_ply"] == tmp_path / SEQ / FRAME / "k1.object.ply"
    pred = read_prediction(tmp_path, SEQ, FRAME, 1)
    assert not pred.human_only
    np.testing.assert_allclose(pred.person.pose, person["pose"])
    np.testing.assert_allclose(pred.person.trans, person["trans"])
    np.testing.assert_allclose(pred.person.vertices, v, atol=1e-6)
    np.testing.assert_array_equal(pred.person.faces, f)
    np.testing.assert_allclose(pred.obj.rotation, R)
    assert pred.obj.scale == pytest.approx(1.1)
    np.testing.assert_allclose(pred.obj.vertices, v * 2, atol=1e-6)


def test_human_only_and_missing(tmp_path):
    write_prediction(tmp_path, SEQ, FRAME, 2, person=PersonPrediction(pose=np.zeros(72), betas=np.zeros(10)))
    pred = read_prediction(tmp_path, SEQ, FRAME, 2)
    assert pred.human_only and pred.person.pose.shape == (72,)
    np.testing.assert_array_equal(pred.person.trans, np.zeros(3))
    with pytest.raises(PredictionMissingError, match="k1.person"):
        read_prediction(tmp_path, SEQ, FRAME, 1)


def test_bad_files_are_named(tmp_path):
    paths = prediction_paths(tmp_path, SEQ, FRAME, 1)
    paths["person_pkl"].parent.mkdir(parents=True)
    paths["person_pkl"].write_bytes(b"not a pickle")
    with pytest.raises(BehaveFormatError, match="k1.person.pkl"):
        read_prediction(tmp_path, SEQ, FRAME, 1)
    # a pickle that names a callable is refused before anything runs
    paths["person_pkl"].write_bytes(b"cos\nsystem\n(S'echo hi'\ntR.")
    with pytest.raises(BehaveFormatError, match="refused pickle"):
        read_prediction(tmp_path, SEQ, FRAME, 1)
    write_prediction(tmp_path, SEQ, FRAME, 1, person=PersonPrediction(pose=np.zeros(72), betas=np.zeros(10)))
    paths["object_pkl"].write_bytes(pickle.dumps({"rotation": np.eye(3) * 2, "translation": np.zeros(3)}))
    with pytest.raises(BehaveFormatError, match="not a rotation"):
        read_prediction(tmp_path, SEQ, FRAME, 1)


def test_writer_rejects_bad_parameters(tmp_path):
    with pytest.raises(ValueError, match="72 or 156"):
        PersonPrediction(pose=np.zeros(10), betas=np.zeros(10))
    with pytest.raises(ValueError, match="not a rotation"):
        ObjectPrediction(rotation=-np.eye(3), translation=np.zeros(3))
    with pytest.raises(ValueError, match="needs a person"):
        write_prediction(tmp_path, SEQ, FRAME, 1)


def test_records_state_what_they_hold():
    with pytest.raises(ValueError, match="needs a pose"):
        PersonPrediction()
    with pytest.raises(ValueError, match="without betas"):
        PersonPrediction(pose=np.zeros(72))
    with pytest.raises(ValueError, match=r"vertices: expected finite \(V, 3\)"):
        PersonPrediction(vertices=np.zeros((4, 2)))
    with pytest.raises(ValueError, match="without a translation"):
        ObjectPrediction(rotation=np.eye(3))
    with pytest.raises(ValueError, match="positive"):
        ObjectPrediction(rotation=np.eye(3), translation=np.zeros(3), scale=0.0)
    person = PersonPrediction(pose=np.zeros((1, 72)), betas=[0.0] * 10)
    assert person.has_parameters and person.pose.shape == (72,) and person.trans.tolist() == [0.0] * 3
    mesh = PersonPrediction(vertices=np.zeros((3, 3)), faces=[[0, 1, 2]])
    assert not mesh.has_parameters and mesh.faces.dtype == np.int64
    assert not Prediction(person=mesh).obj and Prediction(person=mesh).human_only


def test_rhobin_results_both_layouts(tmp_path):
    R = axis_angle_to_matrix(np.array([0.0, 0.5, 0.0]))
    per_sequence = {SEQ: {"frames": ["t0001.000", "t0002.000"], "gender": "male",
                          "poses": np.zeros((2, 72)), "betas": np.ones((2, 10)), "trans": np.zeros((2, 3)),
                          "obj_rots": np.stack([R, R]), "obj_trans": np.ones((2, 3)),
                          "obj_scales": [1.0, 0.9]}}
    path = tmp_path / "results.pkl"
    path.write_bytes(pickle.dumps(per_sequence))
    preds = read_rhobin_results(path, kinect=1)
    assert sorted(preds) == [(SEQ, "t0001.000", 1), (SEQ, "t0002.000", 1)]
    assert preds[(SEQ, "t0002.000", 1)].obj.scale == pytest.approx(0.9)
    np.testing.assert_allclose(preds[(SEQ, "t0001.000", 1)].obj.rotation, R)

    per_image = {f"{SEQ}/t0001.000/k2": {"vertices": np.zeros((5, 3), np.float16)},
                 f"{SEQ}_t0002.000_k2": {"pose": np.zeros(156), "betas": np.zeros(10), "trans": np.zeros(3),
                                         "obj_rot": R, "obj_trans": np.zeros(3)}}
    path.write_bytes(pickle.dumps(per_image))
    preds = read_rhobin_results(path)
    assert preds[(SEQ, "t0001.000", 2)].human_only
    assert preds[(SEQ, "t0002.000", 2)].obj.translation.shape == (3,)

    path.write_bytes(pickle.dumps({"no-frame-id": {"pose": np.zeros(72)}}))
    with pytest.raises(ValueError, match="no-frame-id"):
        read_rhobin_results(path)
    path.write_bytes(pickle.dumps({SEQ: {"frames": ["t0001.000"], "poses": np.zeros((0, 72))}}))
    with pytest.raises(ValueError, match="t0001.000"):
        read_rhobin_results(path)
