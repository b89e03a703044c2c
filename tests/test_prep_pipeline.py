"""chore-prep end to end on a small BEHAVE-format tree written through the writer.

The GT person mesh is the output of a small stand-in body model (a capsule posed rigidly by the global
orientation, with hips as joints 1 and 2), so the tests stay fast and do not depend on model files;
the shipped free body model is exercised by the last test.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time
from pathlib import Path

import cv2
import numpy as np
import pytest
import trimesh
from trimesh.triangles import closest_point

from chore_eval.behave import pose_object
from chore_eval.behave import writer as bw
from chore_eval.body import PosedBody
from chore_eval.common.parallel import ExecutionOptions
from chore_eval.geometry.camera import invert_rigid, kinect_color_intrinsics, project, transform_points
from chore_eval.geometry.rotations import axis_angle_to_matrix
from chore_eval.model.items import ITEM_KEYS, item_path, iter_items, list_items, load_item
from chore_eval.model.variants import DEPTH_AWARE, DIRECT_PERSPECTIVE, VARIANTS, WEAK_PERSPECTIVE
from preprocessing.manifest import MANIFEST_COLUMNS, read_manifest
from preprocessing.pipeline import PrepInputError, prepare_dataset
from preprocessing.prepare import PrepConfig
from preprocessing.targets import QuerySettings

SIZE = (256, 192)
K = kinect_color_intrinsics(SIZE[0] / 2048)
CENTER = np.array([0.0, 0.0, 2.6])
SEQ_TRAIN, SEQ_TEST = "Date01_Sub01_boxsmall", "Date03_Sub06_boxsmall"
SERIAL = ExecutionOptions(workers=1)  # in this process: quick and deterministic
CONFIG = PrepConfig(queries=QuerySettings(counts=(300, 600, 600)), resolution=64, seed=3)


def _capsule() -> trimesh.Trimesh:
    capsule = trimesh.creation.capsule(height=1.2, radius=0.2, count=[10, 10])
    vertices = capsule.vertices @ axis_angle_to_matrix(np.array([np.pi / 2, 0.0, 0.0])).T
    return trimesh.Trimesh(vertices, capsule.faces, process=False)


class StandInBody:
    """A rigid capsule 'body model': pose[:3] rotates it about its centre, trans moves it."""

    def __init__(self) -> None:
        mesh = _capsule()
        self.template = np.asarray(mesh.vertices)
        self.faces = np.asarray(mesh.faces)
        self.part_labels = np.digitize(self.template[:, 1], np.linspace(-0.8, 0.8, 13)).astype(np.int64)
        self.joints = np.zeros((52, 3))
        self.joints[1], self.joints[2] = [0.1, 0.15, 0.02], [-0.1, 0.15, 0.02]

    def pose_arrays(self, pose: np.ndarray, betas: np.ndarray, trans: np.ndarray,
                    vertices: bool = True) -> PosedBody:
        R = axis_angle_to_matrix(np.asarray(pose)[:3])
        return PosedBody(self.template @ R.T + trans if vertices else None, self.joints @ R.T + trans)


BODY = StandInBody()


@pytest.fixture
def stand_in_body(monkeypatch):
    import chore_eval.body

    monkeypatch.setattr(chore_eval.body, "shared_body_model_for_mesh",
                        lambda num_vertices, gender, model_dir=None, part_labels=None: BODY)
    return BODY


def kinect_pose(kinect: int) -> tuple[np.ndarray, np.ndarray]:
    """Local-to-world (R, t): Kinect 1 is the world; Kinect 0 looks at CENTER from 35° to the side."""
    R = axis_angle_to_matrix(np.array([0.0, np.radians({0: -35.0, 1: 0.0}[kinect]), 0.0]))
    return R, CENTER - R @ np.array([0.0, 0.0, CENTER[2]])


def _hull_mask(points_cam: np.ndarray) -> np.ndarray:
    mask = np.zeros((SIZE[1], SIZE[0]), np.uint8)
    uv = np.round(project(points_cam, K)).astype(np.int32)
    cv2.fillConvexPoly(mask, cv2.convexHull(uv), 1)
    return mask.astype(bool)


def write_prep_tree(root: Path, seed: int = 0) -> Path:
    """Two sequences × frames × Kinects 0, 1, with the bad entries described in the test docstrings."""
    rng = np.random.default_rng(seed)
    for k in (0, 1):
        bw.write_intrinsics(root, k, K, SIZE, K, SIZE, color_to_depth=(np.eye(3), np.zeros(3)))
        for date in ("Date01", "Date03"):
            bw.write_config(root, date, k, *kinect_pose(k))
    box = trimesh.creation.box(extents=(0.4, 0.3, 0.3))
    template_v = np.asarray(box.vertices) + [0.05, -0.02, 0.1]
    bw.write_template(root, "boxsmall", template_v, box.faces)
    frames = {SEQ_TRAIN: [1.0, 2.0, 3.0], SEQ_TEST: [1.0, 4.0, 5.0, 6.0]}
    for seq, times in frames.items():
        bw.write_sequence_info(root, seq, [0, 1], "male" if "Sub01" in seq else "female", "boxsmall")
        for seconds in times:
            frame_dir = root / "sequences" / seq / bw.frame_name(seconds)
            trans = CENTER + rng.uniform(-0.1, 0.1, 3)
            if seconds == 4.0:
                trans = np.array([0.0, 0.0, 4.3])  # depth-aware scale ≈ 0.51 → skipped by the scale rule
            pose = np.concatenate([rng.normal(0, 0.2, 3), rng.normal(0, 0.1, 153)])
            person_v = BODY.pose_arrays(pose, np.zeros(10), trans).vertices
            faces = BODY.faces
            if seconds == 5.0:  # a valid mesh that is not the body model's: the item fails
                person_v, faces = person_v[:-10], faces[(faces < len(person_v) - 10).all(axis=1)]
            bw.write_person_fit(frame_dir, pose, rng.normal(0, 0.5, 10), trans, person_v, faces)
            angle, obj_trans = rng.normal(0, 0.5, 3), trans + np.array([0.4, 0.1, -0.3])
            obj_v = pose_object(template_v, angle, obj_trans)
            bw.write_object_fit(frame_dir, "boxsmall", angle, obj_trans, obj_v, box.faces)
            for k in (0, 1):
                R_w2c, t_w2c = invert_rigid(*kinect_pose(k))
                person_mask = _hull_mask(transform_points(person_v, R_w2c, t_w2c))
                obj_mask = _hull_mask(transform_points(obj_v, R_w2c, t_w2c)) & ~person_mask
                if seconds == 6.0:  # nothing segmented: the item fails, naming the masks
                    person_mask = obj_mask = np.zeros_like(person_mask)
                color = rng.integers(0, 256, (SIZE[1], SIZE[0], 3), dtype=np.uint8)
                bw.write_view(frame_dir, k, color=color, person_mask=person_mask, obj_mask=obj_mask)
    # Inventory problems: a corrupt fit pickle (whole frame) and a missing colour image (one view).
    (root / "sequences" / SEQ_TRAIN / "t0003.000" / "person" / "fit02" / "person_fit.pkl").write_bytes(
        b"junk"
    )
    (root / "sequences" / SEQ_TRAIN / "t0002.000" / "k0.color.jpg").unlink()
    bw.write_split(root, [SEQ_TRAIN], [SEQ_TEST])
    return root


@pytest.fixture
def prep_tree(tmp_path: Path) -> Path:
    return write_prep_tree(tmp_path / "behave")


def _rows(out: Path) -> dict[tuple[str, str], dict]:
    rows = read_manifest(out / "manifest.csv")
    keys = [(r["item"], r["variant"]) for r in rows]
    assert len(keys) == len(set(keys)), "duplicate manifest rows"
    return dict(zip(keys, rows, strict=True))


def _view_mesh(root: Path, seq: str, frame: str, kinect: int, what: str) -> tuple[np.ndarray, np.ndarray]:
    """Independent reading of a GT mesh in the view frame (trimesh + config.json, not the library)."""
    folder = root / "sequences" / seq / frame
    path = (
        folder / "person/fit02/person_fit.ply"
        if what == "person"
        else folder / "boxsmall/fit01/boxsmall_fit.ply"
    )
    mesh = trimesh.load(path, process=False)
    config = json.loads(
        (root / "calibs" / seq.split("_")[0] / "config" / str(kinect) / "config.json").read_text()
    )
    R, t = np.reshape(config["rotation"], (3, 3)), np.asarray(config["translation"])
    return (np.asarray(mesh.vertices) - t) @ R, np.asarray(mesh.faces)  # R^T (v - t)


def _brute_udf(points: np.ndarray, vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    tri = vertices[faces]
    pp = np.repeat(points, len(tri), axis=0)
    d = np.linalg.norm(closest_point(np.tile(tri, (len(points), 1, 1)), pp) - pp, axis=1)
    return d.reshape(len(points), len(tri)).min(axis=1)


def test_prepare_all_variants_statuses_and_invariants(prep_tree, tmp_path, stand_in_body):
    out = tmp_path / "prep"
    summary = prepare_dataset(prep_tree, out, CONFIG, execution=SERIAL, progress=False)
    rows = _rows(out)
    assert (out / "manifest.csv").read_text().splitlines()[0] == ",".join(MANIFEST_COLUMNS)
    # Inventory skips: the corrupt pickle skips the frame (no kinect), the missing image one view.
    frame_skip = rows[(f"{SEQ_TRAIN}/t0003.000", DEPTH_AWARE)]
    assert frame_skip["status"] == "skipped" and "person_fit.pkl" in frame_skip["reason"]
    assert frame_skip["kinect"] == ""
    view_skip = rows[(f"{SEQ_TRAIN}/t0002.000/k0", WEAK_PERSPECTIVE)]
    assert view_skip["status"] == "skipped" and "k0.color.jpg" in view_skip["reason"]
    # Scale rule: recorded for every variant, with the depth-aware factor.
    for variant in VARIANTS:
        far = rows[(f"{SEQ_TEST}/t0004.000/k1", variant)]
        assert far["status"] == "skipped" and "outside [0.6, 1.5]" in far["reason"]
        assert float(far["scale"]) == pytest.approx(2.2 / 4.3, rel=0.05)
        assert not item_path(out, variant, SEQ_TEST, "t0004.000", 1).exists()
        bad = rows[(f"{SEQ_TEST}/t0005.000/k0", variant)]
        assert bad["status"] == "failed" and "person_fit.ply" in bad["reason"] and "vertices" in bad["reason"]
    done = [r for r in rows.values() if r["status"] == "done"]
    empty = rows[(f"{SEQ_TEST}/t0006.000/k1", DEPTH_AWARE)]
    assert (
        empty["status"] == "failed" and "k1.person_mask.jpg" in empty["reason"] and "empty" in empty["reason"]
    )
    assert summary.done == len(done) == 3 * 5 and summary.failed == 3 * 4 and summary.kept == 0
    assert {r["reason"] for r in done} == {""}

    seq, frame, kinect = SEQ_TRAIN, "t0001.000", 0
    items = {v: load_item(item_path(out, v, seq, frame, kinect)) for v in VARIANTS}
    human_v, human_f = _view_mesh(prep_tree, seq, frame, kinect, "person")
    obj_v, obj_f = _view_mesh(prep_tree, seq, frame, kinect, "object")
    pkl = prep_tree / "sequences" / seq / frame / "boxsmall/fit01/boxsmall_fit.pkl"
    import pickle

    angle = pickle.loads(pkl.read_bytes())["angle"]
    R_w2c = kinect_pose(kinect)[0].T
    for variant, item in items.items():
        assert set(item) == set(ITEM_KEYS)
        scale, shift = float(item["scale"]), item["shift"]
        human, obj = scale * human_v + shift, scale * obj_v + shift
        centre = item["body_center"]
        if variant == DEPTH_AWARE:
            assert centre[2] == pytest.approx(2.2, abs=1e-9) and np.all(shift == 0)
            np.testing.assert_allclose(project(human, K), project(human_v, K), rtol=1e-6)
            np.testing.assert_allclose(project(obj, K), project(obj_v, K), rtol=1e-6)
        elif variant == DIRECT_PERSPECTIVE:
            assert scale == 1.0 and np.all(shift == 0)
        else:
            assert scale == 1.0 and shift[0] == shift[1] == 0 and centre[2] == pytest.approx(2.2, abs=1e-9)
        np.testing.assert_allclose(item["object_offset"], obj.mean(0) - centre, atol=1e-9)
        np.testing.assert_allclose(item["object_rotation"], R_w2c @ axis_angle_to_matrix(angle), atol=1e-9)
        np.testing.assert_allclose(item["K"], K, atol=1e-9)
        # Exact UDFs and nearest-vertex parts, against an independent brute force on a subset.
        pick = np.random.default_rng(0).choice(len(item["points"]), 150, replace=False)
        p = item["points"][pick].astype(np.float64)
        np.testing.assert_allclose(item["udf_human"][pick], _brute_udf(p, human, human_f), atol=5e-6)
        np.testing.assert_allclose(item["udf_object"][pick], _brute_udf(p, obj, obj_f), atol=5e-6)
        nearest = np.linalg.norm(p[:, None] - human[None], axis=2).argmin(axis=1)
        np.testing.assert_array_equal(item["parts"][pick], BODY.part_labels[nearest])
        assert item["image"].shape == (5, 64, 64)
        np.testing.assert_array_equal(item["sigmas"], [0.08, 0.02, 0.003])
        assert np.bincount(item["point_set"]).tolist() == [303, 606, 606]
    # The three variants share the crop and image, and direct/weak differ by exactly the shift.
    np.testing.assert_array_equal(items[DEPTH_AWARE]["image"], items[WEAK_PERSPECTIVE]["image"])
    diff = items[WEAK_PERSPECTIVE]["body_center"] - items[DIRECT_PERSPECTIVE]["body_center"]
    np.testing.assert_allclose(diff, items[WEAK_PERSPECTIVE]["shift"], atol=1e-12)
    assert json.loads((out / "provenance.json").read_text())["seeds"] == {"seed": 3}
    assert json.loads((out / "split.json").read_text()) == {"test": [SEQ_TEST], "train": [SEQ_TRAIN]}
    assert [r.sequence for r in list_items(out, DEPTH_AWARE, split="test")] == [SEQ_TEST] * 2


def test_resume_after_a_killed_run_and_overwrite(prep_tree, tmp_path, stand_in_body):
    out = tmp_path / "prep"
    config = PrepConfig(variants=(DEPTH_AWARE,), queries=QuerySettings(counts=(100, 200, 200)), resolution=32)
    prepare_dataset(prep_tree, out, config, split="train", execution=SERIAL, progress=False)
    files = sorted((out / DEPTH_AWARE).glob("*/*/k*.npz"))
    assert len(files) == 3
    before = {f: (f.stat().st_mtime_ns, f.read_bytes()) for f in files}
    # What a killed run leaves: a truncated file, a missing one, a stray temporary.
    corrupt, missing, kept = files
    corrupt.write_bytes(corrupt.read_bytes()[:100])
    missing.unlink()
    stray = kept.parent / ".tmp-k9.npz.x1y2.npz"
    stray.write_bytes(b"partial")
    os.utime(kept, ns=(1_000_000_000, 1_000_000_000))
    summary = prepare_dataset(prep_tree, out, config, split="all", execution=SERIAL, progress=False)
    assert kept.stat().st_mtime_ns == 1_000_000_000  # valid file untouched
    assert corrupt.read_bytes() == before[corrupt][1] and missing.read_bytes() == before[missing][1]
    assert not stray.exists()
    rows = _rows(out)
    assert (
        rows[(f"{SEQ_TRAIN}/{kept.parent.name}/{kept.stem}", DEPTH_AWARE)]["reason"]
        == "kept valid existing file"
    )
    assert summary.kept == 1 and summary.done == 3 + 2  # train items, plus the test split's good items
    # Other settings cannot silently mix with the existing items.
    with pytest.raises(PrepInputError, match="z0"):
        prepare_dataset(
            prep_tree, out, PrepConfig(variants=(DEPTH_AWARE,), z0=2.0), execution=SERIAL, progress=False
        )
    summary = prepare_dataset(prep_tree, out, config, execution=SERIAL, overwrite=True, progress=False)
    assert summary.kept == 0 and kept.stat().st_mtime_ns != 1_000_000_000
    assert kept.read_bytes() == before[kept][1]  # same seed, same bytes
    # An item that has become unusable since: its old file goes, so files and manifest agree.
    (prep_tree / "sequences" / SEQ_TRAIN / "t0001.000" / "k1.person_mask.jpg").unlink()
    prepare_dataset(prep_tree, out, config, execution=SERIAL, progress=False)
    assert not item_path(out, DEPTH_AWARE, SEQ_TRAIN, "t0001.000", 1).exists()
    done = {
        (r["sequence"], r["frame"], int(r["kinect"])) for r in _rows(out).values() if r["status"] == "done"
    }
    assert done == {(r.sequence, r.frame, r.kinect) for r in list_items(out, DEPTH_AWARE)}


def test_items_of_an_older_format_are_recomputed_on_resume(prep_tree, tmp_path, stand_in_body):
    out = tmp_path / "prep"
    config = PrepConfig(variants=(DEPTH_AWARE,), queries=QuerySettings(counts=(100, 200, 200)), resolution=32)
    prepare_dataset(prep_tree, out, config, split="train", execution=SERIAL, progress=False)
    old, current = sorted((out / DEPTH_AWARE).glob("*/*/k*.npz"))[:2]
    expected = old.read_bytes()
    with np.load(old) as data:  # format 1 had no format_version key
        np.savez(old, **{key: data[key] for key in data.files if key != "format_version"})
    summary = prepare_dataset(prep_tree, out, config, split="train", execution=SERIAL, progress=False)
    assert old.read_bytes() == expected
    assert summary.recomputed == 1 and summary.kept == 2
    rows = _rows(out)
    assert rows[(f"{SEQ_TRAIN}/{old.parent.name}/{old.stem}", DEPTH_AWARE)]["reason"] == (
        "recomputed item format 1 file as format 2"
    )
    assert rows[(f"{SEQ_TRAIN}/{current.parent.name}/{current.stem}", DEPTH_AWARE)]["reason"] == (
        "kept valid existing file"
    )


def test_two_workers_write_the_same_items(prep_tree, tmp_path, stand_in_body):
    config = PrepConfig(variants=(DEPTH_AWARE,), queries=QuerySettings(counts=(100, 200, 200)), resolution=32)
    one, two = tmp_path / "one", tmp_path / "two"
    prepare_dataset(prep_tree, one, config, execution=SERIAL, progress=False)
    prepare_dataset(prep_tree, two, config, execution=ExecutionOptions(workers=2), progress=False)
    files = sorted(p.relative_to(one) for p in one.glob(f"{DEPTH_AWARE}/*/*/k*.npz"))
    assert len(files) == 5
    for rel in files:
        assert (one / rel).read_bytes() == (two / rel).read_bytes()
    assert (one / "manifest.csv").read_text().count("\n") == (two / "manifest.csv").read_text().count("\n")


def test_cli_runs_and_rejects_bad_input(prep_tree, tmp_path, stand_in_body, capsys):
    from preprocessing.cli import main

    out = tmp_path / "prep"
    status = main(
        [
            str(prep_tree),
            "-o",
            str(out),
            "--split",
            "test",
            "--kinects",
            "1",
            "--points",
            "50,50,50",
            "--resolution",
            "16",
            "--workers",
            "1",
            "--variant",
            "all",
        ]
    )
    assert status == 1  # the failing item (mismatched mesh) sets the status; the run finished
    captured = capsys.readouterr()
    assert "1 done" not in captured.out and "failed" in captured.out
    rows = _rows(out)
    assert rows[(f"{SEQ_TEST}/t0001.000/k1", WEAK_PERSPECTIVE)]["status"] == "done"
    assert load_item(item_path(out, DIRECT_PERSPECTIVE, SEQ_TEST, "t0001.000", 1))["image"].shape == (
        5,
        16,
        16,
    )
    assert main([str(tmp_path), "-o", str(out)]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("chore-prep: error:") and "not a BEHAVE root" in err and "\n" not in err


def write_free_model_tree(root: Path, frames: int = 1, seed: int = 5) -> list[tuple[np.ndarray, np.ndarray]]:
    """Frames of one sequence seen by Kinect 1 (the world frame) whose GT person mesh is the shipped free
    body model posed by the fit. Returns each frame's (vertices, joints)."""
    from chore_eval.body import load_body_model

    model = load_body_model("free", "male")
    rng = np.random.default_rng(seed)
    for k in (0, 1):
        bw.write_intrinsics(root, k, K, SIZE, K, SIZE, color_to_depth=(np.eye(3), np.zeros(3)))
        bw.write_config(root, "Date01", k, *kinect_pose(k))
    box = trimesh.creation.box(extents=(0.4, 0.3, 0.3))
    bw.write_template(root, "boxsmall", box.vertices, box.faces)
    bw.write_sequence_info(root, SEQ_TRAIN, [1], "male", "boxsmall")
    posed_frames = []
    for index in range(frames):
        frame_dir = root / "sequences" / SEQ_TRAIN / bw.frame_name(index + 1.0)
        pose = np.concatenate([[np.pi, 0, 0], rng.normal(0, 0.1, 153)])  # upright in BEHAVE's y-down world
        betas, trans = rng.normal(0, 0.5, 10), np.array([0.05, 0.1, 2.9])
        person_v, joints = model.pose_arrays(pose, betas, trans)
        posed_frames.append((person_v, joints))
        bw.write_person_fit(frame_dir, pose, betas, trans, person_v, model.faces)
        angle, obj_trans = np.array([0.1, 0.5, 0.0]), trans + [0.45, 0.2, -0.2]
        obj_v = pose_object(box.vertices, angle, obj_trans)
        bw.write_object_fit(frame_dir, "boxsmall", angle, obj_trans, obj_v, box.faces)
        person_mask = _hull_mask(person_v)
        bw.write_view(
            frame_dir,
            1,
            color=rng.integers(0, 256, (SIZE[1], SIZE[0], 3), dtype=np.uint8),
            person_mask=person_mask,
            obj_mask=_hull_mask(obj_v) & ~person_mask,
        )
    bw.write_split(root, [SEQ_TRAIN], [])
    return posed_frames


def test_real_free_body_model_item(tmp_path):
    """No stand-in: the GT mesh is the shipped free model posed by the fit; parts and centre come from it."""
    from chore_eval.body import load_body_model

    model = load_body_model("free", "male")
    root = tmp_path / "behave"
    [(person_v, joints)] = write_free_model_tree(root)
    out = tmp_path / "prep"
    config = PrepConfig(variants=(DEPTH_AWARE,), queries=QuerySettings(counts=(200, 400, 400)), resolution=32)
    summary = prepare_dataset(root, out, config, execution=SERIAL, progress=False)
    assert summary.done == 1, read_manifest(out / "manifest.csv")
    item = load_item(item_path(out, DEPTH_AWARE, SEQ_TRAIN, "t0001.000", 1))
    mid_hip = (joints[1] + joints[2]) / 2  # Kinect 1 is the world frame
    np.testing.assert_allclose(item["body_center"], mid_hip * 2.2 / mid_hip[2], atol=1e-9)
    assert float(item["scale"]) == pytest.approx(2.2 / mid_hip[2])
    human = float(item["scale"]) * person_v
    p = item["points"][::25].astype(np.float64)
    nearest = np.linalg.norm(p[:, None] - human[None], axis=2).argmin(axis=1)
    np.testing.assert_array_equal(item["parts"][::25], model.part_labels[nearest])
    assert set(np.unique(item["parts"])) > {0, 11}  # several body parts are hit


@pytest.mark.slow
def test_resume_after_killing_a_real_run(tmp_path):
    """Kill a real ``chore-prep`` process mid-run, run again: nothing lost, nothing duplicated, the items
    the killed run finished are kept untouched."""
    root, out = tmp_path / "behave", tmp_path / "prep"
    frames = 8
    write_free_model_tree(root, frames=frames)
    cmd = [
        sys.executable,
        "-m",
        "preprocessing.cli",
        str(root),
        "-o",
        str(out),
        "--workers",
        "1",
        "--points",
        "3000,6000,6000",
        "--resolution",
        "32",
    ]
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        deadline = time.monotonic() + 300
        while proc.poll() is None and time.monotonic() < deadline:
            if len(list(out.glob(f"{DEPTH_AWARE}/*/*/k*.npz"))) >= 2:
                break
            time.sleep(0.02)
    finally:
        proc.kill()
        proc.wait()
    finished = {p: p.stat().st_mtime_ns for p in out.glob(f"{DEPTH_AWARE}/*/*/k*.npz")}
    assert 2 <= len(finished) < frames, "the run was not killed mid-way"
    config = PrepConfig(
        variants=(DEPTH_AWARE,), queries=QuerySettings(counts=(3000, 6000, 6000)), resolution=32
    )
    summary = prepare_dataset(root, out, config, execution=SERIAL, progress=False)
    assert summary.done == frames and summary.kept == len(finished) and summary.failed == 0
    assert {p: p.stat().st_mtime_ns for p in finished} == finished
    rows = _rows(out)  # asserts no duplicate rows
    assert len(rows) == frames and all(r["status"] == "done" for r in rows.values())
    assert not list(out.rglob(".tmp-*"))
    assert len(list_items(out, DEPTH_AWARE)) == frames


@pytest.mark.slow
def test_synthetic_tree_end_to_end(synth_root, tmp_path):
    """The generator's tree (free body model, procedural objects, ray-cast masks): every inventory item
    is prepared or skipped with a reason, and the stored points line up with the rendered masks."""
    from chore_eval.model.crop import to_crop_pixels
    from preprocessing.inventory import build_inventory

    out = tmp_path / "prep"
    config = PrepConfig(
        variants=(DEPTH_AWARE,), queries=QuerySettings(counts=(500, 1000, 2000)), resolution=128
    )
    summary = prepare_dataset(synth_root, out, config, execution=ExecutionOptions(workers=2), progress=False)
    inventory = build_inventory(synth_root)
    rows = _rows(out)
    assert summary.failed == 0, [r["reason"] for r in rows.values() if r["status"] == "failed"]
    totals = inventory["totals"]
    assert summary.done + summary.skipped == len(rows) == totals["items"] + totals["skipped"]
    assert summary.done >= 12
    for row in rows.values():
        assert row["status"] == "done" or row["reason"]
    hits = []
    for item in iter_items(out, DEPTH_AWARE):
        assert item["body_center"][2] == pytest.approx(2.2)
        near = item["point_set"] == 2
        assert np.median(np.minimum(item["udf_human"], item["udf_object"])[near]) < 0.004
        uv = to_crop_pixels(project(item["points"][near].astype(np.float64), item["K"]), item["crop"], 128)
        inside = np.all((uv >= 0) & (uv <= 127), axis=1)
        pix = np.round(uv[inside]).astype(int)
        union = (item["image"][3] > 0) | (item["image"][4] > 0)
        hits.append(union[pix[:, 1], pix[:, 0]].mean())
        assert len(np.unique(item["parts"])) >= 8
    assert np.median(hits) > 0.8, hits  # ~0.92 here; a 6 px shift of the principal point gives ~0.6
