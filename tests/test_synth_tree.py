"""End-to-end checks of a generated synthetic BEHAVE tree (the session fixture ``synth_root``)."""

from __future__ import annotations

import functools
import hashlib
import json
import re
from pathlib import Path

import cv2
import numpy as np
import pandas as pd
import pytest
import torch

from chore_eval.behave import (
    BehaveRoot,
    pose_object,
    read_depth,
    read_mask,
    read_mesh,
    read_mocap,
    read_object_fit,
    read_openpose,
    read_person_fit,
    template_paths,
)
from chore_eval.body import load_body_model
from chore_eval.cli.synth import main as synth_main
from chore_eval.common.parallel import ExecutionOptions
from chore_eval.geometry.camera import project
from chore_eval.geometry.distances import MeshQuery
from chore_eval.geometry.procrustes import similarity_transform
from chore_eval.synth.generate import SynthConfig, generate
from chore_eval.synth.procedural import CATEGORIES
from chore_eval.synth.simulate import MOCAP_V2V_RANGE
from preprocessing.inventory import build_inventory

pytestmark = pytest.mark.slow


def _frames(root: Path):
    behave = BehaveRoot(root)
    for info in behave.sequences():
        for frame in info.frames():
            yield behave, info, frame


@functools.cache
def _model(gender: str):
    return load_body_model("free", gender)


def test_tree_layout_split_and_templates(synth_root):
    behave = BehaveRoot(synth_root)
    names = [s.name for s in behave.sequences()]
    assert len(names) == 3
    for name in names:
        assert re.fullmatch(r"Date0\d_Sub0[1-8]_[a-z]+_[a-z]+\d*", name), name
    split = json.loads((synth_root / "split.json").read_text())
    assert split["train"] and split["test"]
    assert all(n.startswith("Date03_") for n in split["test"])
    assert not any(n.startswith("Date03_") for n in split["train"])
    info = json.loads((synth_root / "sequences" / names[0] / "info.json").read_text())
    assert info["intrinsic"] == "../../calibs/intrinsics" and info["config"].startswith("../../calibs/Date0")
    assert info["kinects"] == [0, 1, 2, 3]
    for category in CATEGORIES:
        simplified, full = template_paths(synth_root, category)
        assert simplified.is_file() and full.is_file(), category
    assert (synth_root / "objects/monitor/monitor_closed_f1000.ply").is_file()
    assert (synth_root / "objects/chairwood/chairwood_f2500.ply").is_file()
    for seq in behave.sequences():
        assert [f.name for f in seq.frames()] == ["t0003.000", "t0004.000"]
    assert (synth_root / "provenance.json").is_file()


def test_dry_run_finds_every_item(synth_root):
    inventory = build_inventory(synth_root)
    assert inventory["totals"]["skipped"] == 0
    assert inventory["totals"]["items"] == 3 * 2 * 4


def test_object_fits_reproduce_their_meshes(synth_root):
    for behave, info, frame in _frames(synth_root):
        pkl, ply = frame.object_fit_paths()
        fit = read_object_fit(pkl)
        template = behave.template(info.object)
        posed = pose_object(template.vertices, fit["angle"], fit["trans"])
        vertices, faces = read_mesh(ply)
        np.testing.assert_allclose(posed, vertices, atol=1e-6)
        np.testing.assert_array_equal(faces, template.faces)


def test_person_fits_reproduce_their_meshes_through_the_free_model(synth_root):
    for _, info, frame in _frames(synth_root):
        pkl, ply = frame.person_fit_paths()
        fit = read_person_fit(pkl)
        assert fit["pose"].shape == (156,)
        model = _model(info.gender)
        with torch.no_grad():
            out = model(pose=torch.as_tensor(fit["pose"][None]), betas=torch.as_tensor(fit["betas"][None]),
                        trans=torch.as_tensor(fit["trans"][None]))
        vertices, faces = read_mesh(ply)
        np.testing.assert_allclose(out.vertices[0].numpy(), vertices, atol=1e-6)
        np.testing.assert_array_equal(faces, model.faces)


def test_meshes_project_inside_their_masks_and_depth_is_exact(synth_root):
    for behave, info, frame in _frames(synth_root):
        person, faces = read_mesh(frame.person_fit_paths()[1])
        obj, obj_faces = read_mesh(frame.object_fit_paths()[1])
        for k in info.kinects:
            calib = behave.calibration(info, k)
            pm = read_mask(frame.view_file("person_mask", k))
            om = read_mask(frame.view_file("obj_mask", k))
            full = read_mask(frame.view_file("obj_full", k))
            both = cv2.dilate((pm | om).astype(np.uint8), np.ones((3, 3), np.uint8)).astype(bool)
            uv = np.rint(project(calib.world_to_camera(person), calib.color_K)).astype(int)
            h, w = pm.shape
            ok = (uv[:, 0] >= 0) & (uv[:, 0] < w) & (uv[:, 1] >= 0) & (uv[:, 1] < h)
            assert ok.mean() > 0.99
            # Every person vertex lands on the person or (where it hides the body) on the object.
            assert both[uv[ok, 1], uv[ok, 0]].mean() > 0.98, (frame.path, k)
            assert not (om & ~cv2.dilate(full.astype(np.uint8), np.ones((3, 3), np.uint8)).astype(bool)).any()
            # Depth at person pixels back-projects onto the person mesh (exact up to mm rounding).
            depth = read_depth(frame.view_file("depth", k))
            v, u = np.nonzero(pm)
            pick = np.linspace(0, len(u) - 1, min(200, len(u))).astype(int)
            z = depth[v[pick], u[pick]]
            K = calib.color_K
            pts = np.stack([(u[pick] - K[0, 2]) / K[0, 0] * z, (v[pick] - K[1, 2]) / K[1, 1] * z, z], axis=1)
            cam_person = calib.world_to_camera(person)
            d = MeshQuery(cam_person, faces).unsigned_distance(pts)
            assert np.median(d) < 0.003 and np.percentile(d, 95) < 0.02
            # The object mask agrees with the projected posed template.
            uv_o = np.rint(project(calib.world_to_camera(obj), calib.color_K)).astype(int)
            ok_o = (uv_o[:, 0] >= 0) & (uv_o[:, 0] < w) & (uv_o[:, 1] >= 0) & (uv_o[:, 1] < h)
            dil = cv2.dilate(full.astype(np.uint8), np.ones((3, 3), np.uint8)).astype(bool)
            assert dil[uv_o[ok_o, 1], uv_o[ok_o, 0]].mean() > 0.98
            assert len(obj_faces)


def test_object_occlusion_spreads_across_views(synth_root):
    ratios = []
    for _, info, frame in _frames(synth_root):
        for k in info.kinects:
            visible = read_mask(frame.view_file("obj_mask", k)).sum()
            full = read_mask(frame.view_file("obj_full", k)).sum()
            assert full > 0
            ratios.append(visible / full)
    ratios = np.array(ratios)
    assert (ratios < 0.3).any(), ratios
    assert (ratios >= 0.3).mean() > 0.6, ratios
    stats = pd.read_csv(synth_root / "synth_stats.csv")
    assert len(stats) == len(ratios)
    # The recorded numbers are the masks' (jpg masks read back exactly).
    np.testing.assert_allclose(np.sort(stats["visibility"]), np.sort(ratios), atol=1e-3)
    assert stats["contact_ok"].all()
    assert stats["penetration_m"].max() < 0.015


def test_simulated_detectors(synth_root):
    for behave, info, frame in _frames(synth_root):
        model = _model(info.gender)
        gt, _ = read_mesh(frame.person_fit_paths()[1])
        fit = read_person_fit(frame.person_fit_paths()[0])
        with torch.no_grad():
            out = model(pose=torch.as_tensor(fit["pose"][None]), betas=torch.as_tensor(fit["betas"][None]),
                        trans=torch.as_tensor(fit["trans"][None]))
        body25 = model.body25(out.vertices, out.joints)[0].numpy()
        for k in info.kinects:
            calib = behave.calibration(info, k)
            # FrankMocap: the json pose/shape gives the ply's shape; both err 6–8 cm from the GT.
            mocap = read_mocap(frame.view_file("mocap_json", k))
            mesh, _ = read_mesh(frame.view_file("mocap_ply", k))
            with torch.no_grad():
                posed = model(pose=torch.as_tensor(mocap["pose"][None]),
                              betas=torch.as_tensor(mocap["betas"][None])).vertices[0].numpy()
            np.testing.assert_allclose(posed - posed.mean(0), mesh - mesh.mean(0), atol=1e-4)
            gt_cam = calib.world_to_camera(gt)
            v2v = np.linalg.norm(similarity_transform(mesh, gt_cam)(mesh) - gt_cam, axis=1).mean()
            assert MOCAP_V2V_RANGE[0] - 0.01 < v2v < MOCAP_V2V_RANGE[1] + 0.01, v2v
            # OpenPose: confident joints sit near the GT projection.
            keypoints = read_openpose(frame.view_file("openpose", k))
            gt_uv = project(calib.world_to_camera(body25), calib.color_K)
            confident = keypoints[:, 2] > 0.5
            assert confident.sum() >= 10
            err = np.linalg.norm(keypoints[confident, :2] - gt_uv[confident], axis=1)
            assert np.median(err) < 0.02 * calib.color_K[0, 0]


def _hashes(root: Path) -> dict[str, str]:
    return {str(p.relative_to(root)): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(root.rglob("*")) if p.is_file()}


def test_same_seed_same_bytes(tmp_path):
    config = dict(sequences=1, frames=1, categories=("boxtiny",), image_scale=0.06, seed=7,
                  execution=ExecutionOptions(workers=1))
    generate(SynthConfig(out_root=tmp_path / "a", **config), progress=False)
    generate(SynthConfig(out_root=tmp_path / "b", **config), progress=False)
    a, b = _hashes(tmp_path / "a"), _hashes(tmp_path / "b")
    assert len(a) > 60 and a == b
    generate(SynthConfig(out_root=tmp_path / "c", **{**config, "seed": 8}), progress=False)
    c = _hashes(tmp_path / "c")
    changed = [name for name in a if name.endswith(".color.jpg") and c.get(name) != a[name]]
    assert changed


def test_cli_errors_are_one_line_with_status_2(tmp_path, capsys):
    assert synth_main([str(tmp_path / "x"), "--categories", "sofa"]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("chore-synth: error:") and "sofa" in err and "\n" not in err
    assert synth_main([str(tmp_path / "x"), "--frames", "0"]) == 2
    (tmp_path / "y" / "sequences").mkdir(parents=True)
    assert synth_main([str(tmp_path / "y")]) == 2
    assert "--overwrite" in capsys.readouterr().err
