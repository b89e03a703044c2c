"""Rebuilding the free model from anny reproduces the shipped files, on every machine.

The faces tests need no anny; the rebuild tests run only where anny is installed (``make test`` installs it).
"""

from __future__ import annotations

import numpy as np
import pytest

from chore_eval.body import GENDERS, free_model_path, load_body_model, read_model_file
from chore_eval.body.files import FREE_BUILD_LIBRARIES, free_model_build_versions
from chore_eval.body.free_build import (
    TIED_QUAD_DIAGONALS,
    anny_quads,
    build_version_differences,
    free_model_faces,
    installed_build_versions,
    triangulate_quads,
)


def _grid(n: int, shear: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
    """An n x n grid of unit squares (parallelograms when ``shear``): vertices (V, 3), quads (Q, 4)."""
    y, x = np.mgrid[0 : n + 1, 0 : n + 1]
    vertices = np.stack([x.ravel() + shear * y.ravel(), y.ravel(), np.zeros(x.size)], axis=1).astype(float)
    ids = np.arange((n + 1) ** 2).reshape(n + 1, n + 1)
    quads = np.stack([ids[:-1, :-1], ids[:-1, 1:], ids[1:, 1:], ids[1:, :-1]], axis=-1).reshape(-1, 4)
    return vertices, quads


def _float_rule(quads: np.ndarray, vertices: np.ndarray) -> np.ndarray:
    """anny's own rule: split along a-c when it is shorter in float64, else along b-d."""
    a, b, c, d = quads.T
    along_ac = np.linalg.norm(vertices[a] - vertices[c], axis=1) < np.linalg.norm(
        vertices[b] - vertices[d], axis=1
    )
    first = np.where(along_ac[:, None], quads[:, [0, 1, 2]], quads[:, [0, 1, 3]])
    second = np.where(along_ac[:, None], quads[:, [2, 3, 0]], quads[:, [3, 1, 2]])
    return np.stack([first, second], axis=1).reshape(-1, 3)


def _last_bit_noise(vertices: np.ndarray, seed: int) -> np.ndarray:
    """Each coordinate moved by at most one unit in the last place, as another CPU's kernels may round."""
    step = np.random.default_rng(seed).integers(-1, 2, size=vertices.shape)
    down = np.where(step < 0, np.nextafter(vertices, -np.inf), vertices)
    return np.where(step > 0, np.nextafter(vertices, np.inf), down)


def test_quads_split_along_the_shorter_diagonal_as_anny_does():
    vertices, quads = _grid(2)
    vertices[4] += [0.2, 0.2, 0.0]  # the centre vertex moves: every quad gets one shorter diagonal
    triangles = triangulate_quads(quads, vertices, frozenset())
    np.testing.assert_array_equal(triangles, _float_rule(quads, vertices))
    np.testing.assert_array_equal(anny_quads(triangles), quads)
    assert triangles.shape == (2 * len(quads), 3)


def test_tied_quads_follow_the_record_not_the_last_bit():
    vertices, quads = _grid(3)  # unit squares: both diagonals exactly as long
    rng = np.random.default_rng(0)
    along_ac = rng.random(len(quads)) < 0.5
    record = frozenset(
        tuple(sorted((int(q[0]), int(q[2])) if ac else (int(q[1]), int(q[3]))))
        for q, ac in zip(quads, along_ac, strict=True)
    )
    expected = triangulate_quads(quads, vertices, record)
    float_rule = []
    for seed in range(8):
        noisy = _last_bit_noise(vertices, seed)
        np.testing.assert_array_equal(triangulate_quads(quads, noisy, record), expected)
        float_rule.append(_float_rule(quads, noisy))
    # the float comparison (anny's rule) does depend on the last bits: the factor this record removes
    assert any((f != float_rule[0]).any() for f in float_rule[1:])


def test_an_unrecorded_or_stale_tie_is_an_error():
    vertices, quads = _grid(2)
    with pytest.raises(ValueError, match="no recorded split"):
        triangulate_quads(quads, vertices, frozenset())
    sheared, quads = _grid(2, shear=0.3)  # no ties at all
    with pytest.raises(ValueError, match="match no quad"):
        triangulate_quads(quads, sheared, frozenset({(0, 4)}))


def test_triangles_that_are_not_quad_halves_are_rejected():
    with pytest.raises(ValueError, match="not the two halves of one quad"):
        anny_quads(np.array([[0, 1, 2], [3, 4, 5]]))
    with pytest.raises(ValueError, match="even number"):
        anny_quads(np.zeros((3, 3), dtype=np.int64))


def test_shipped_files_record_their_build_versions():
    recorded = free_model_build_versions()
    assert sorted(recorded) == sorted(FREE_BUILD_LIBRARIES)
    for gender in GENDERS:
        assert free_model_build_versions(free_model_path(gender)) == recorded
    differences = build_version_differences(recorded, {**recorded, "numpy": "0.0.1"})
    assert differences == [f"numpy {recorded['numpy']} (installed 0.0.1)"]


def _version_note() -> str:
    differences = build_version_differences(free_model_build_versions(), installed_build_versions())
    if not differences:
        return "the installed versions are the ones the shipped model records"
    return "installed versions differ from the shipped model's record: " + ", ".join(differences)


@pytest.mark.slow
def test_faces_do_not_depend_on_the_last_bits_of_annys_template():
    """Another machine's anny cache: the template rounded differently and anny's own split of it."""
    anny = pytest.importorskip("anny")
    import torch
    from anny.utils.mesh_utils import triangulate_faces

    model = anny.Anny()
    shipped = load_body_model("free", "neutral").faces
    np.testing.assert_array_equal(free_model_faces(model), shipped, err_msg=_version_note())
    quads = anny_quads(model.faces.numpy())
    noisy = torch.as_tensor(_last_bit_noise(model.template_vertices.numpy(), seed=1))
    elsewhere = type("AnnyElsewhere", (), {})()
    elsewhere.template_vertices = noisy
    elsewhere.faces = torch.as_tensor(triangulate_faces(noisy, quads.tolist()), dtype=torch.int64)
    assert (elsewhere.faces.numpy() != shipped).any(), "the injected rounding should change anny's own split"
    np.testing.assert_array_equal(free_model_faces(elsewhere), shipped, err_msg=_version_note())
    assert len(TIED_QUAD_DIAGONALS) == 56


@pytest.mark.slow
def test_rebuild_reproduces_shipped_model(tmp_path):
    pytest.importorskip("anny")
    from chore_eval.body.free_build import build_free_model, write_free_model

    note = _version_note()
    with np.load(free_model_path("neutral")) as shipped:
        samples, seed = int(shipped["build_samples"]), int(shipped["build_seed"])
    paths = write_free_model(tmp_path, build_free_model(samples=samples, seed=seed))
    assert sorted(p.name for p in paths) == sorted(f"free_smplh_{g}.npz" for g in GENDERS)
    for gender in GENDERS:
        new = read_model_file(tmp_path / f"free_smplh_{gender}.npz")
        old = load_body_model("free", gender)
        np.testing.assert_array_equal(new.faces, old.faces, err_msg=note)
        np.testing.assert_allclose(new.weights, old.skinning_weights, atol=1e-6, err_msg=note)
        np.testing.assert_allclose(new.template, old.template, atol=1e-5, err_msg=note)
        np.testing.assert_allclose(new.regressor, old.joint_regressor, atol=1e-4, err_msg=note)
        np.testing.assert_allclose(new.shapedirs, old.shapedirs, atol=1e-4, err_msg=note)
        assert new.landmarks == old.landmarks, note
        assert free_model_build_versions(tmp_path / f"free_smplh_{gender}.npz") == installed_build_versions()
        with np.load(tmp_path / f"free_smplh_{gender}.npz") as data:
            assert str(data["gender"]) == gender
            assert data["posedirs"].shape == (new.template.shape[0], 3, 459) and not data["posedirs"].any()
