"""Part labels from CHORE's per-vertex part file (smpl_parts_dense.pkl), read through the allow-list."""

from __future__ import annotations

import os
import pickle

import numpy as np
import pytest

from chore_eval.body import PartLabelsError, load_body_model, read_part_labels, shared_body_model_for_mesh
from chore_eval.body.skeleton import PART_NAMES
from chore_eval.cli.eval import main as eval_main
from preprocessing import prepare
from preprocessing.cli import build_parser, prep_config
from tests.fixtures.body_files import random_model_arrays, write_npz


def _part_file(path, labels, order=None, protocol=2):
    names = list(PART_NAMES) if order is None else order
    parts = {name: [int(v) for v in np.flatnonzero(labels == PART_NAMES.index(name))] for name in names}
    path.write_bytes(pickle.dumps(parts, protocol=protocol))
    return path


def test_read_part_labels_by_name_whatever_the_key_order(tmp_path) -> None:
    labels = np.random.default_rng(0).integers(0, 14, 120)
    path = _part_file(tmp_path / "parts.pkl", labels, order=list(reversed(PART_NAMES)))
    np.testing.assert_array_equal(read_part_labels(path, 120), labels)


@pytest.mark.parametrize("break_it, message", [
    (lambda d: d.pop("torso"), r"missing \['torso'\]"),
    (lambda d: d.update(tail=[0]), r"unknown \['tail'\]"),
    (lambda d: d["head"].append(d["torso"][0]), "already labelled"),
    (lambda d: d["head"].pop(), "labels 119 of the body model's 120 vertices"),
    (lambda d: d["head"].append(500), "outside 0..119"),
])
def test_bad_part_files_name_the_file_and_the_problem(tmp_path, break_it, message) -> None:
    labels = np.arange(120) % 14
    parts = {name: [int(v) for v in np.flatnonzero(labels == i)] for i, name in enumerate(PART_NAMES)}
    break_it(parts)
    path = tmp_path / "parts.pkl"
    path.write_bytes(pickle.dumps(parts, protocol=2))
    with pytest.raises(PartLabelsError, match=message) as error:
        read_part_labels(path, 120)
    assert str(path) in str(error.value)


def test_a_part_file_naming_a_callable_is_refused(tmp_path) -> None:
    path = tmp_path / "evil.pkl"
    path.write_bytes(pickle.dumps({"head": os.system}))
    with pytest.raises(PartLabelsError, match="posix.system|os.system"):
        read_part_labels(path, 120)


def test_user_model_takes_the_file_labels(tmp_path) -> None:
    rng = np.random.default_rng(1)
    write_npz(tmp_path / "smplh_male.npz", random_model_arrays(rng, num_vertices=120))
    default = load_body_model("smplh", "male", tmp_path)
    assert default.part_labels_source == "skinning weights"
    labels = (default.part_labels + 1) % 14  # differs from the skinning-based labels everywhere
    path = _part_file(tmp_path / "parts.pkl", labels)
    model = load_body_model("smplh", "male", tmp_path, part_labels=path)
    np.testing.assert_array_equal(model.part_labels, labels)
    assert model.part_labels_source == str(path)
    with pytest.raises(PartLabelsError, match="13718 vertices"):  # a 120-vertex file on the free model
        load_body_model("free", "male", part_labels=path)


def test_chore_prep_option_reaches_the_body_model_and_the_resume_check(tmp_path, monkeypatch) -> None:
    rng = np.random.default_rng(2)
    write_npz(tmp_path / "smplh_male.npz", random_model_arrays(rng, num_vertices=6890))
    monkeypatch.setenv("CHORE_BODY_MODELS", str(tmp_path))
    labels = np.arange(6890) % 14
    path = _part_file(tmp_path / "smpl_parts_dense.pkl", labels)
    labelled = shared_body_model_for_mesh(6890, "male", None, str(path))
    np.testing.assert_array_equal(labelled.part_labels, labels)
    assert not np.array_equal(shared_body_model_for_mesh(6890, "male").part_labels, labels)
    config = prep_config(build_parser().parse_args([str(tmp_path), "--part-labels", str(path)]))
    assert config.part_labels == str(path.resolve())
    assert config.content_settings()["part_labels"].startswith("sha256:")
    assert prepare.PrepConfig().content_settings()["part_labels"] is None
    with pytest.raises(ValueError, match="no such file"):
        prep_config(build_parser().parse_args([str(tmp_path), "--part-labels", str(tmp_path / "none.pkl")]))


def test_chore_eval_run_refuses_a_file_that_does_not_fit_before_any_view(tmp_path, capsys) -> None:
    path = _part_file(tmp_path / "parts.pkl", np.arange(6890) % 14)
    code = eval_main(["run", "--method", "phosa", str(tmp_path / "nowhere"), "-o", str(tmp_path / "out"),
                      "--part-labels", str(path)])
    err = capsys.readouterr().err
    assert code == 2 and "parts.pkl" in err and "13718" in err and err.count("\n") == 1
