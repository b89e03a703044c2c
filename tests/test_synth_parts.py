"""Unit tests of the synthetic generator's parts: templates, rig, poses, placement, renderer, simulators."""

from __future__ import annotations

import numpy as np
import pytest
import torch
import trimesh

from chore_eval.body import load_body_model
from chore_eval.geometry.camera import KINECT_COLOR_FX, project
from chore_eval.geometry.distances import MeshQuery
from chore_eval.synth import poses, render, rig, scenes, simulate
from chore_eval.synth.procedural import BOX_SIZES, CATEGORIES, SIMPLIFIED_FACES, build_template


@pytest.fixture(scope="module")
def free_male():
    return load_body_model("free", "male")


def _posed(model, key: poses.KeyPose, yaw: float = 0.0, betas=None):
    betas = np.zeros(10) if betas is None else betas
    with torch.no_grad():
        rest = model(pose=torch.zeros(1, 156, dtype=torch.float64),
                     betas=torch.as_tensor(betas[None], dtype=torch.float64))
        rest_j = rest.joints[0].numpy()
        pose = poses.pose_vector(key, rest_j, yaw)
        out = model(pose=torch.as_tensor(pose[None]), betas=torch.as_tensor(betas[None], dtype=torch.float64))
    return out.vertices[0].numpy(), out.joints[0].numpy(), pose


# --- templates -----------------------------------------------------------------------------------------

def test_all_twenty_templates_are_watertight_with_behave_like_face_counts():
    assert len(CATEGORIES) == 20
    for name in CATEGORIES:
        t = build_template(name)
        for v, f in ((t.vertices, t.faces), (t.full_vertices, t.full_faces)):
            assert trimesh.Trimesh(v, f, process=False).is_watertight, name
        target = SIMPLIFIED_FACES.get(name, 1000)
        assert 0.5 * target < len(t.faces) < 2.0 * target, (name, len(t.faces))
        assert len(t.full_faces) > len(t.faces), name
        assert len(t.face_parts) == len(t.faces) and t.face_parts.max() < len(t.part_names)
        assert abs(t.vertices[:, 1].min()) < 1e-9  # stands on the floor


def test_template_sizes_are_metric_and_realistic():
    for name, (w, h, d) in BOX_SIZES.items():
        np.testing.assert_allclose(build_template(name).extents, [w, h, d], atol=2e-3)
    heights = {n: build_template(n).extents[1] for n in CATEGORIES}
    assert 0.85 < heights["chairwood"] < 1.1 and 0.9 < heights["chairblack"] < 1.2
    assert 0.4 < heights["stool"] < 0.55 and 0.6 < heights["yogaball"] < 0.7
    assert heights["yogamat"] < 0.02 and build_template("yogamat").extents[2] > 1.5
    assert 0.65 < heights["tablesquare"] < 0.8
    chair = build_template("chairwood")
    assert {"seat", "backrest"} <= set(chair.part_names)
    assert sum(p.startswith("leg") for p in chair.part_names) == 4


def test_template_inside_test_is_exact_outside_the_bounding_box():
    # Parts never share a face, so the ray-parity inside test has no false positives.
    rng = np.random.default_rng(0)
    points = rng.uniform(-1.0, 1.5, size=(20000, 3))
    for name in ("chairblack", "plasticcontainer", "suitcase", "backpack"):
        t = build_template(name)
        inside = MeshQuery(t.vertices, t.faces).signed_distance(points) < 0
        in_box = np.all((points > t.vertices.min(0)) & (points < t.vertices.max(0)), axis=1)
        assert inside.any() and not (inside & ~in_box).any(), name


def test_unknown_category_is_a_clear_error():
    with pytest.raises(ValueError, match="unknown object category 'sofa'"):
        build_template("sofa")


# --- rig ----------------------------------------------------------------------------------------------

def test_rig_geometry_and_world_frame():
    r = rig.make_rig(np.random.default_rng(3), 0.25)
    assert r.size == (512, 384)
    np.testing.assert_allclose(r.K[0, 0], KINECT_COLOR_FX * 0.25)
    R1, t1 = r.local_to_world(rig.WORLD_KINECT)
    np.testing.assert_allclose(R1, np.eye(3), atol=1e-12)
    np.testing.assert_allclose(t1, 0.0, atol=1e-12)
    horizontal = np.linalg.norm(r.cam_t[:, [0, 2]], axis=1)
    assert np.all((horizontal >= 2.0) & (horizontal <= 3.5))
    for k in range(rig.NUM_KINECTS):
        R, _ = r.local_to_world(k)
        np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-9)
        assert np.isclose(np.linalg.det(R), 1.0)
        # The scene centre is in front of every camera and projects inside its image.
        Rc, tc = r.scene_to_camera(k)
        p = Rc @ np.array([0.0, 0.9, 0.0]) + tc
        u, v = project(p, r.K)
        assert p[2] > 1.5 and 0 < u < r.size[0] and 0 < v < r.size[1]
    assert rig.image_size(1.0) == (2048, 1536)
    with pytest.raises(ValueError, match="image scale"):
        rig.image_size(0.0)


def test_ray_table_backprojects_pixels():
    K = rig.DEPTH_K
    table = rig.ray_table(K, rig.DEPTH_SIZE)
    assert table.shape == (576, 640, 2)
    point = np.append(table[100, 200], 1.0) * 2.0
    np.testing.assert_allclose(project(point, K), [200, 100], atol=1e-3)


# --- poses --------------------------------------------------------------------------------------------

def test_pose_vector_points_bones_where_authored(free_male):
    key = poses.carry(0.4)
    verts, joints, pose = _posed(free_male, key)
    assert pose.shape == (156,)
    # In the chest frame (no spine bend here), the left forearm points as authored.
    fore = joints[poses.L_WRIST] - joints[poses.L_ELBOW]
    np.testing.assert_allclose(fore / np.linalg.norm(fore), key.l_fore, atol=1e-6)
    thigh = joints[poses.R_KNEE] - joints[poses.R_HIP]
    np.testing.assert_allclose(thigh / np.linalg.norm(thigh), key.r_thigh, atol=1e-6)
    # Facing +z: the hands are in front of the pelvis.
    assert joints[poses.L_WRIST, 2] > joints[poses.PELVIS, 2] + 0.2


def test_yaw_turns_the_body(free_male):
    _, j0, _ = _posed(free_male, poses.STAND, 0.0)
    _, j90, _ = _posed(free_male, poses.STAND, 90.0)
    # Turned by 90° about y, the left hip (at +x) moves to −z.
    assert j90[poses.L_HIP, 2] < j90[poses.PELVIS, 2] - 0.05
    assert j0[poses.L_HIP, 0] > j0[poses.PELVIS, 0] + 0.05


def test_interpolation_is_smooth():
    rng = np.random.default_rng(0)
    a, b = poses.vary(poses.SIT, rng), poses.vary(poses.STAND, rng)
    alphas = [poses.smooth_alpha(i, 11) for i in range(11)]
    assert alphas[0] == 0.0 and np.isclose(alphas[-1], 1.0) and np.all(np.diff(alphas) > 0)
    steps = [np.linalg.norm(poses.interpolate(a, b, x).l_thigh - poses.interpolate(a, b, y).l_thigh)
             for x, y in zip(alphas[:-1], alphas[1:], strict=True)]
    # No jumps: ease-in/out keeps every step within twice the average one.
    assert max(steps) < 2.0 * np.mean(steps)
    np.testing.assert_allclose(poses.interpolate(a, b, 0.0).l_thigh, a.l_thigh)


# --- placement ----------------------------------------------------------------------------------------

@pytest.mark.parametrize("category, action", [
    ("boxlarge", "carry"), ("boxsmall", "lift"), ("chairwood", "sit"), ("yogaball", "sit"),
    ("toolbox", "lift"), ("backpack", "back"), ("tablesquare", "move"), ("yogamat", "lie"),
    ("yogamat", "stand"),
])
def test_placement_touches_the_right_parts_without_interpenetration(free_male, category, action):
    mode = scenes.mode_of(category, action)
    key = poses.action_keys(mode, *build_template(category).extents[:2])[1]
    if mode == "sit":
        with torch.no_grad():
            rest_j = free_male(pose=torch.zeros(1, 156, dtype=torch.float64)).joints[0].numpy()
        key = poses.seated(key, scenes.SEAT_HEIGHT[category], rest_j)
    verts, _, _ = _posed(free_male, key, yaw=30.0)
    labels = free_male.part_labels
    t = build_template(category)
    placed = scenes.place_object(mode, t, verts, labels, 30.0, np.random.default_rng(1))
    body = verts + placed.body_offset
    obj = (t.vertices - t.vertices.mean(0)) @ placed.rotation.T + placed.center
    assert placed.penetration < 0.015, placed
    touching = scenes.contact_parts(body, labels, obj, t.faces)
    assert touching & scenes.CONTACT_PARTS[mode], (touching, mode)
    assert obj[:, 1].min() > -0.01  # never below the floor
    if mode in ("sit", "stand_on", "lie_on"):
        assert body[:, 1].min() > -0.05
    else:
        assert abs(body[:, 1].min()) < 1e-9  # standing on the floor


# --- renderer -----------------------------------------------------------------------------------------

def _box_scene(light=(0.0, 1.0, 0.0)):
    person = trimesh.creation.box(extents=(0.4, 1.0, 0.3))
    person.apply_translation([0.0, 0.5, 0.0])
    obj = trimesh.creation.box(extents=(0.3, 0.3, 0.3))
    obj.apply_translation([0.3, 0.6, -0.6])  # partly behind the person, seen from +z
    style = render.random_room(np.random.default_rng(0))
    return render.FrameScene(person.vertices, person.faces, np.full((len(person.faces), 3), 0.8),
                             obj.vertices, obj.faces, np.full((len(obj.faces), 3), 0.3), style,
                             np.asarray(light, dtype=float))


def test_render_depth_masks_and_occlusion_are_exact():
    frame = _box_scene()
    position = np.array([0.0, 0.5, 3.0])
    cam_R = rig.look_at(position, np.array([0.0, 0.5, 0.0]))
    K = np.array([[200.0, 0, 160.0], [0, 200.0, 120.0], [0, 0, 1]])
    view = render.FrameRenderer(frame).render(K, (320, 240), cam_R, position, np.random.default_rng(0))
    assert view.color.shape == (240, 320, 3) and view.color.dtype == np.uint8
    # The person's front face is the plane z = 0.15 in the scene, 2.85 m from the camera.
    np.testing.assert_allclose(view.depth[120, 160], 2.85, atol=1e-4)
    assert view.person_mask[120, 160] and not view.obj_mask[120, 160]
    # The object is partly hidden: visible ⊂ full, and a pixel behind the person is full but not visible.
    assert np.all(view.obj_full[view.obj_mask])
    assert (view.obj_full & view.person_mask).any()
    assert 0 < view.obj_mask.sum() < view.obj_full.sum()
    assert not (view.person_mask & view.obj_mask).any()
    # Pixels on the object have depth ≈ its front face (z = −0.45 → 3.45 m).
    obj_depths = view.depth[view.obj_mask]
    assert np.all(np.abs(obj_depths - 3.45) < 0.2)


def test_render_shading_follows_the_light():
    position = np.array([0.0, 0.5, 3.0])
    cam_R = rig.look_at(position, np.array([0.0, 0.5, 0.0]))
    K = np.array([[200.0, 0, 160.0], [0, 200.0, 120.0], [0, 0, 1]])
    lit = render.FrameRenderer(_box_scene((0.0, 0.0, 1.0))).render(K, (320, 240), cam_R, position,
                                                                   np.random.default_rng(0), noise=0.0)
    grazing = render.FrameRenderer(_box_scene((1.0, 0.0, 0.0))).render(K, (320, 240), cam_R, position,
                                                                       np.random.default_rng(0), noise=0.0)
    assert lit.color[120, 160].mean() > grazing.color[120, 160].mean() + 50


# --- simulators ---------------------------------------------------------------------------------------

def test_openpose_confidence_reflects_occlusion_and_image_bounds():
    K = np.array([[500.0, 0, 320.0], [0, 500.0, 240.0], [0, 0, 1]])
    kp = np.tile([0.0, 0.0, 2.0], (25, 1))
    kp[1] = [10.0, 0.0, 2.0]  # far outside the image
    kp[2] = [0.0, 0.0, -1.0]  # behind the camera
    kp[3] = [0.2, 0.1, 2.0]  # behind a surface at 1.5 m
    depth = np.full((480, 640), 2.0, dtype=np.float32)
    u, v = np.rint(project(kp[3], K)).astype(int)
    depth[v, u] = 1.5
    out = simulate.simulate_openpose(kp, K, (640, 480), depth, np.random.default_rng(0))
    np.testing.assert_array_equal(out[1], 0.0)
    np.testing.assert_array_equal(out[2], 0.0)
    assert out[3, 2] < 0.3 and np.all(out[[0, 4, 5], 2] > 0.5)
    assert np.all(np.abs(out[[0, 4, 5], :2] - [320, 240]) < 15)


def test_mocap_error_is_in_the_frankmocap_range(free_male):
    verts, _, pose = _posed(free_male, poses.carry(0.4), yaw=20.0)
    trans = np.array([0.1, -0.2, 2.5])
    estimates = simulate.simulate_mocap(free_male, np.stack([pose, pose]), np.zeros(10),
                                        np.stack([trans, trans]), np.stack([verts + trans, verts + trans]),
                                        np.random.default_rng(0))
    lo, hi = simulate.MOCAP_V2V_RANGE
    for est in estimates:
        assert est.pose.shape == (72,) and est.betas.shape == (10,)
        assert lo - 0.01 <= est.v2v <= hi + 0.01, est.v2v
        # The mesh sits near the GT in the camera frame (a regressor's placement error, not metres).
        assert np.linalg.norm(est.vertices.mean(0) - (verts + trans).mean(0)) < 0.5
    assert not np.allclose(estimates[0].pose, estimates[1].pose)


def test_regeneration_drops_only_its_own_stale_sequences(tmp_path):
    import json

    from chore_eval.synth.generate import _remove_stale_sequences

    for name in ("Date01_Sub01_boxtiny_carry", "Date02_Sub02_stool_sit", "Date09_Sub01_mine_keep"):
        (tmp_path / "sequences" / name).mkdir(parents=True)
    made = ["Date01_Sub01_boxtiny_carry", "Date02_Sub02_stool_sit"]
    (tmp_path / "provenance.json").write_text(json.dumps({"config": {"generator": "chore-synth",
                                                                     "sequence_names": made}}))
    _remove_stale_sequences(tmp_path, {"Date01_Sub01_boxtiny_carry"})
    assert sorted(p.name for p in (tmp_path / "sequences").iterdir()) == [
        "Date01_Sub01_boxtiny_carry", "Date09_Sub01_mine_keep"]


def test_people_look_different_from_the_front_and_the_back(free_male):
    """Front/back cues (face vs hair, shirt front panel, toe caps) that tell a body's left from right."""
    from chore_eval.synth import appearance

    rest = np.asarray(free_male.template)
    labels = np.asarray(free_male.part_labels)
    look = appearance.random_appearance(np.random.default_rng(3))
    colors = appearance.body_vertex_colors(look, labels, rest, float(rest[:, 1].max()))
    torso, feet = labels == 11, np.isin(labels, (1, 6))
    panel = (colors == look.shirt_front).all(axis=1)
    toes = (colors == look.toe_caps).all(axis=1)
    assert panel.sum() > 100 and torso[panel].all() and toes.sum() > 20 and feet[toes].all()
    # every panel vertex is on the front (+z) half of the torso, every toe vertex on the front of a foot
    assert rest[panel, 2].min() >= np.median(rest[torso, 2])
    assert rest[toes, 2].mean() > rest[feet & ~toes, 2].mean() + 0.03
