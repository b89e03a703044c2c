"""Finding user SMPL / SMPL-H files (smplx and BEHAVE layouts, any case, env var), their errors, and
``body_model_for_mesh``."""

from __future__ import annotations

import pickle

import numpy as np
import pytest

from chore_eval.body import (
    MODEL_DIR_ENV,
    BodyModelError,
    BodyModelNotFoundError,
    body_model_for_mesh,
    find_model_file,
    free_model_num_vertices,
    load_body_model,
)
from chore_eval.body.keypoints import SMPL_LANDMARKS
from tests.fixtures.body_files import random_model_arrays, write_npz, write_official_pkl


@pytest.fixture(scope="module")
def arrays():
    return random_model_arrays(np.random.default_rng(5), num_vertices=60)


@pytest.mark.parametrize(
    "relative",
    [
        "smplh/SMPLH_MALE.pkl",
        "SMPLH_male.pkl",
        "smplh/smplh_male.PKL",
        "smplh_male.npz",
        "smplh/male/model.npz",
    ],
)
def test_finds_smplh_in_known_layouts(tmp_path, arrays, relative):
    path = tmp_path / relative
    path.parent.mkdir(parents=True, exist_ok=True)
    (write_npz if path.suffix == ".npz" else write_official_pkl)(path, arrays)
    assert find_model_file("smplh", "male", tmp_path) == path
    model = load_body_model("smplh", "male", tmp_path)
    assert model.num_joints == 52 and model.gender == "male"
    with pytest.raises(BodyModelNotFoundError):
        find_model_file("smplh", "female", tmp_path)


def test_finds_smpl_official_and_smplx_names(tmp_path):
    arrays = random_model_arrays(np.random.default_rng(1), num_joints=24, num_vertices=40)
    write_official_pkl(tmp_path / "basicModel_f_lbs_10_207_0_v1.0.0.pkl", arrays)
    (tmp_path / "smpl").mkdir()
    write_official_pkl(tmp_path / "smpl" / "SMPL_NEUTRAL.pkl", arrays)
    assert find_model_file("smpl", "female", tmp_path).name == "basicModel_f_lbs_10_207_0_v1.0.0.pkl"
    assert find_model_file("smpl", "neutral", tmp_path).name == "SMPL_NEUTRAL.pkl"
    assert load_body_model("smpl", "neutral", tmp_path).num_joints == 24


def test_environment_variable_is_the_default_folder(tmp_path, arrays, monkeypatch):
    write_official_pkl(tmp_path / "SMPLH_FEMALE.pkl", arrays)
    monkeypatch.setenv(MODEL_DIR_ENV, str(tmp_path))
    assert find_model_file("smplh", "female").parent == tmp_path
    monkeypatch.delenv(MODEL_DIR_ENV)
    with pytest.raises(BodyModelNotFoundError, match=MODEL_DIR_ENV):
        find_model_file("smplh", "female")


def test_missing_file_error_names_files_folders_and_source(tmp_path):
    with pytest.raises(BodyModelNotFoundError) as info:
        load_body_model("smplh", "male", tmp_path)
    message = str(info.value)
    assert "smplh_male.pkl" in message
    assert str(tmp_path) in message and str(tmp_path / "smplh") in message
    assert "mano.is.tue.mpg.de" in message


def test_wrong_joint_count_for_requested_model(tmp_path):
    write_official_pkl(
        tmp_path / "SMPLH_male.pkl", random_model_arrays(np.random.default_rng(2), num_joints=24)
    )
    with pytest.raises(BodyModelError, match="52"):
        load_body_model("smplh", "male", tmp_path)


def test_unsafe_or_broken_files_give_one_line_errors(tmp_path, arrays):
    evil = tmp_path / "SMPLH_male.pkl"
    evil.write_bytes(pickle.dumps({"v_template": print}))
    with pytest.raises(BodyModelError, match="refused"):
        load_body_model("smplh", "male", tmp_path)
    incomplete = dict(arrays)
    del incomplete["weights"]
    write_npz(tmp_path / "smplh_female.npz", incomplete)
    with pytest.raises(BodyModelError, match="missing weights"):
        load_body_model("smplh", "female", tmp_path)
    bad_faces = dict(arrays, f=np.full((3, 3), 10_000))
    write_npz(tmp_path / "smplh_neutral.npz", bad_faces)
    with pytest.raises(BodyModelError, match="faces"):
        load_body_model("smplh", "neutral", tmp_path)
    (tmp_path / "smpl").mkdir()
    (tmp_path / "smpl" / "SMPL_MALE.pkl").write_bytes(b"\x80\x02}q\x00(")
    with pytest.raises(BodyModelError, match="unreadable"):
        load_body_model("smpl", "male", tmp_path)


def test_unknown_model_or_gender():
    with pytest.raises(ValueError, match="unknown body model"):
        load_body_model("mano")
    with pytest.raises(ValueError, match="unknown gender"):
        load_body_model("free", "child")


def test_body_model_for_mesh_picks_by_vertex_count(tmp_path):
    assert body_model_for_mesh(free_model_num_vertices(), "female").name == "free"
    arrays = random_model_arrays(np.random.default_rng(3), num_vertices=6890, posedirs=False)
    write_npz(tmp_path / "SMPLH_male.npz", arrays)
    model = body_model_for_mesh(6890, "male", tmp_path)
    assert model.name == "smplh" and model.num_vertices == 6890
    assert model.landmarks == SMPL_LANDMARKS  # the standard SMPL vertex ids for BODY_25
    with pytest.raises(BodyModelNotFoundError):
        body_model_for_mesh(6890, "female", tmp_path)
    with pytest.raises(BodyModelError, match="123 vertices"):
        body_model_for_mesh(123, "male", tmp_path)
