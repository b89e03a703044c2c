"""The synthetic BEHAVE-format dataset generator (``chore-synth``): plan, then one task per frame.

:func:`plan_dataset` draws everything that spans frames (rigs per date, subjects, sequences, their key
poses and motion) from the seed in the main process; :func:`render_frame` makes one frame (pose the free
body, place the object, render four views, simulate the detectors, write the files) and runs in
parallel through :func:`~chore_eval.common.parallel.parallel_map`. Each frame draws from its own
generator seeded by (seed, sequence, frame), so the bytes written do not depend on the worker count.
"""

from __future__ import annotations

import csv
import io
import json
import shutil
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch
from scipy.spatial.transform import Rotation

from chore_eval.behave import writer
from chore_eval.behave.layout import gender_from_subject
from chore_eval.behave.templates import pose_object
from chore_eval.body import moved_fit, shared_body_model
from chore_eval.common.atomic import write_text_atomic
from chore_eval.common.parallel import ExecutionOptions
from chore_eval.common.provenance import write_provenance
from chore_eval.common.rng import keyed_rng
from chore_eval.synth import appearance, poses, render, rig, scenes, simulate
from chore_eval.synth.procedural import CATEGORIES, build_template

TRAIN_DATES = ("Date01", "Date02", "Date04", "Date05", "Date06", "Date07")
TEST_DATE = "Date03"
SUBJECTS = tuple(f"Sub{i:02d}" for i in range(1, 9))
FIRST_FRAME_S = 3.0
FRAME_STEP_S = 1.0
DEFAULT_IMAGE_SCALE = 0.25


@dataclass
class SynthConfig:
    """Options of one generator run (see ``chore-synth --help``)."""

    out_root: Path
    sequences: int = 4
    frames: int = 3
    categories: tuple[str, ...] = CATEGORIES
    image_scale: float = DEFAULT_IMAGE_SCALE
    seed: int = 0
    execution: ExecutionOptions = field(default_factory=ExecutionOptions)
    #: Library-only: force the action of some categories (e.g. {"backpack": "back"}), else drawn at random.
    actions: dict[str, str] = field(default_factory=dict)

    def validate(self) -> None:
        if self.sequences < 1 or self.frames < 1:
            raise ValueError(f"need at least one sequence and one frame, got {self.sequences} and "
                             f"{self.frames}")
        unknown = [c for c in self.categories if c not in CATEGORIES]
        if unknown or not self.categories:
            raise ValueError(f"unknown object categories {unknown or '(none given)'}; expected some of "
                             f"{', '.join(CATEGORIES)}")
        rig.image_size(self.image_scale)
        for category, action in self.actions.items():
            scenes.mode_of(category, action)


@dataclass
class SequencePlan:
    """Everything that stays fixed (or moves smoothly) over one sequence."""

    name: str
    date: str
    subject: str
    gender: str
    category: str
    action: str
    mode: str
    betas: np.ndarray
    look: appearance.Appearance
    key_start: poses.KeyPose
    key_end: poses.KeyPose
    yaw_start: float
    yaw_end: float
    root_start: np.ndarray  # (2,) scene x, z of the body
    root_end: np.ndarray
    light_start: np.ndarray
    light_end: np.ndarray
    object_seed: int
    index: int


@dataclass
class DatasetPlan:
    """The rigs (one per date), rooms and sequences of a run."""

    rigs: dict[str, rig.Rig]
    rooms: dict[str, render.RoomStyle]
    sequences: list[SequencePlan] = field(default_factory=list)


# Stream ids of :func:`~chore_eval.common.rng.keyed_rng` (integers, so the bytes of every dataset made
# before they had names stay the same). Per date: the rig and the room; per subject: the shape; the
# plan; per subject and date: the look. Per frame: the views and the detectors of sequence i draw from
# (seed, SEQUENCE_STREAMS + i, frame index, VIEW_STREAMS + k | MOCAP_STREAM); per sequence, its object
# seed draws the placement and the object's colours.
RIG_STREAM, ROOM_STREAM, SHAPE_STREAM, PLAN_STREAM, LOOK_STREAM = 1, 2, 3, 4, 5
SEQUENCE_STREAMS = 100
VIEW_STREAMS, MOCAP_STREAM = 10, 20
PLACEMENT_STREAM, OBJECT_COLOUR_STREAM = 0, 1


def _date_of(index: int) -> str:
    # Every fourth sequence (the second, sixth, ...) is on the test date: any two or more sequences
    # have both splits, and about a quarter are test sequences (BEHAVE: 90 of 321).
    if index % 4 == 1:
        return TEST_DATE
    train_index = index - (index + 2) // 4
    return TRAIN_DATES[train_index % len(TRAIN_DATES)]


def plan_dataset(config: SynthConfig) -> DatasetPlan:
    """Draw the run's rigs, rooms and sequences from ``config.seed`` (no files touched)."""
    config.validate()
    dates = sorted({_date_of(i) for i in range(config.sequences)})
    rigs = {d: rig.make_rig(keyed_rng(config.seed, RIG_STREAM, int(d[4:])), config.image_scale)
            for d in dates}
    rooms = {d: render.random_room(keyed_rng(config.seed, ROOM_STREAM, int(d[4:]))) for d in dates}
    subject_shape = {s: np.clip(keyed_rng(config.seed, SHAPE_STREAM, i).normal(0.0, 0.9, 10), -2.0, 2.0)
                     for i, s in enumerate(SUBJECTS)}
    plan = DatasetPlan(rigs, rooms)
    rng = keyed_rng(config.seed, PLAN_STREAM)
    order = list(config.categories)
    rng.shuffle(order)
    names: set[str] = set()
    for i in range(config.sequences):
        date = _date_of(i)
        subject = SUBJECTS[int(rng.integers(len(SUBJECTS)))]
        category = order[i % len(order)]
        action, mode = scenes.modes_for(category)[int(rng.integers(len(scenes.modes_for(category))))]
        if category in config.actions:
            action = config.actions[category]
            mode = scenes.mode_of(category, action)
        name = f"{date}_{subject}_{category}_{action}"
        suffix = 2
        while name in names:
            name = f"{date}_{subject}_{category}_{action}{suffix}"
            suffix += 1
        names.add(name)
        extents = build_template(category).extents
        key_a, key_b = poses.action_keys(mode, float(extents[0]), float(extents[1]))
        r = plan.rigs[date]
        cam1 = r.cam_t[rig.WORLD_KINECT]
        root_start = rng.uniform(-0.25, 0.25, 2)
        walk = 0.35 if mode in ("carry", "table") else 0.08
        root_end = root_start + rng.normal(0.0, walk, 2)
        toward = np.degrees(np.arctan2(cam1[0] - root_start[0], cam1[2] - root_start[1]))
        yaw_start = toward + rng.normal(0.0, 30.0)
        look = appearance.random_appearance(
            keyed_rng(config.seed, LOOK_STREAM, SUBJECTS.index(subject), int(date[4:])))
        plan.sequences.append(SequencePlan(
            name=name, date=date, subject=subject, gender=gender_from_subject(subject), category=category,
            action=action, mode=mode, betas=subject_shape[subject], look=look,
            key_start=poses.vary(key_a, rng), key_end=poses.vary(key_b, rng),
            yaw_start=float(yaw_start), yaw_end=float(yaw_start + rng.normal(0.0, 15.0)),
            root_start=root_start, root_end=root_end,
            light_start=appearance.random_light(rng), light_end=appearance.random_light(rng),
            object_seed=int(rng.integers(2**31)), index=i,
        ))
    return plan


@dataclass
class FrameTask:
    """One frame to generate (picklable; carries its sequence's plan)."""

    out_root: Path
    seed: int
    sequence: SequencePlan
    rig: rig.Rig
    room: render.RoomStyle
    frame_index: int
    num_frames: int

    @property
    def frame_name(self) -> str:
        return writer.frame_name(FIRST_FRAME_S + FRAME_STEP_S * self.frame_index)


_REST: dict[bytes, tuple[np.ndarray, np.ndarray]] = {}


def _rest_body(model, gender: str, betas: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Zero-pose vertices and joints of a body shape (cached per process: a sequence keeps its shape)."""
    key = gender.encode() + np.asarray(betas, dtype=np.float64).tobytes()
    if key not in _REST:
        if len(_REST) > 16:
            _REST.clear()
        _REST[key] = model.pose_arrays(np.zeros(156), betas, np.zeros(3))
    return _REST[key]


@dataclass
class FrameResult:
    """Numbers from one frame, for the run's ``synth_stats.csv``."""

    sequence: str
    frame: str
    penetration: float
    gap: float
    contact_ok: bool
    visibility: list[float]
    mocap_v2v: list[float]


def make_frame(task: FrameTask) -> dict:
    """Pose, place, render and simulate one frame; returns arrays (nothing written).

    Keys: ``person`` dict(pose (156,), betas (10,), trans (3,), vertices (V, 3), faces) in the world
    frame, ``object`` dict(angle (3,), trans (3,), vertices), ``views`` {kinect: dict(render=RenderedView,
    openpose (25, 3), mocap MocapEstimate)}, ``placement`` and ``contact_parts``.
    """
    seq, rg = task.sequence, task.rig
    model = shared_body_model("free", seq.gender)
    template = build_template(seq.category)
    alpha = poses.smooth_alpha(task.frame_index, task.num_frames)
    rest_v, rest_j = _rest_body(model, seq.gender, seq.betas)
    key = poses.interpolate(seq.key_start, seq.key_end, alpha)
    if seq.mode == "sit":
        key = poses.seated(key, scenes.SEAT_HEIGHT.get(seq.category, 0.46), rest_j)
    yaw = (1 - alpha) * seq.yaw_start + alpha * seq.yaw_end
    pose = poses.pose_vector(key, rest_j, yaw)
    v0, _ = model.pose_arrays(pose, seq.betas, np.zeros(3))
    root = (1 - alpha) * seq.root_start + alpha * seq.root_end
    shift = np.array([root[0], 0.0, root[1]])
    labels = np.asarray(model.part_labels)
    placed = scenes.place_object(seq.mode, template, v0 + shift, labels, yaw,
                                 keyed_rng(seq.object_seed, PLACEMENT_STREAM))
    trans_scene = shift + placed.body_offset

    # Scene → world (Kinect 1's colour camera), the fit moved as one rigid body (about the rest pelvis).
    R_sw, t_sw = rg.scene_to_world
    pose_w, trans_w = moved_fit(pose, trans_scene, R_sw, t_sw, rest_j[0])
    verts_w, joints_w = model.pose_arrays(pose_w, seq.betas, trans_w)
    angle_w = Rotation.from_matrix(R_sw @ placed.rotation).as_rotvec()
    obj_trans_w = R_sw @ placed.center + t_sw
    obj_w = pose_object(template.vertices, angle_w, obj_trans_w)

    # Render from the exact GT meshes, brought back to the scene frame.
    verts_s = (verts_w - t_sw) @ R_sw
    obj_s = (obj_w - t_sw) @ R_sw
    look_colors = appearance.body_vertex_colors(seq.look, labels, rest_v, float(rest_v[:, 1].max()))
    light = (1 - alpha) * seq.light_start + alpha * seq.light_end
    frame = render.FrameScene(
        person_vertices=verts_s, person_faces=model.faces,
        person_albedo=appearance.face_colors(look_colors, model.faces),
        object_vertices=obj_s, object_faces=template.faces,
        object_albedo=appearance.object_face_colors(template.part_colors, template.face_parts,
                                                    keyed_rng(seq.object_seed, OBJECT_COLOUR_STREAM)),
        room=task.room, light_dir=light / np.linalg.norm(light),
    )
    renderer = render.FrameRenderer(frame)
    body25_w = np.asarray(model.body25(verts_w, joints_w))
    views, poses_c, trans_c, verts_c = {}, [], [], []
    for k in range(rig.NUM_KINECTS):
        view_rng = keyed_rng(task.seed, SEQUENCE_STREAMS + seq.index, task.frame_index, VIEW_STREAMS + k)
        image = renderer.render(rg.K, rg.size, rg.cam_R[k], rg.cam_t[k], view_rng)
        R_wc, t_wc = rg.world_to_camera(k)
        keypoints = simulate.simulate_openpose(body25_w @ R_wc.T + t_wc, rg.K, rg.size, image.depth, view_rng)
        pose_c, trans_k = moved_fit(pose_w, trans_w, R_wc, t_wc, rest_j[0])
        poses_c.append(pose_c)
        trans_c.append(trans_k)
        verts_c.append(verts_w @ R_wc.T + t_wc)
        views[k] = {"render": image, "openpose": keypoints}
    mocap_rng = keyed_rng(task.seed, SEQUENCE_STREAMS + seq.index, task.frame_index, MOCAP_STREAM)
    mocaps = simulate.simulate_mocap(model, np.stack(poses_c), seq.betas, np.stack(trans_c),
                                     np.stack(verts_c), mocap_rng)
    for k, mocap in enumerate(mocaps):
        views[k]["mocap"] = mocap
    return {
        "person": {"pose": pose_w, "betas": seq.betas, "trans": trans_w, "vertices": verts_w,
                   "faces": model.faces},
        "object": {"angle": angle_w, "trans": obj_trans_w, "vertices": obj_w, "faces": template.faces},
        "views": views, "placement": placed,
        "contact_parts": scenes.contact_parts(verts_s, labels, obj_s, template.faces),
    }


def render_frame(task: FrameTask) -> FrameResult:
    """Make one frame and write its BEHAVE files; returns its numbers. Runs single-threaded for
    byte-stable output whatever the worker count."""
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        data = make_frame(task)
    finally:
        torch.set_num_threads(threads)
    seq = task.sequence
    frame_dir = task.out_root / "sequences" / seq.name / task.frame_name
    person, obj = data["person"], data["object"]
    writer.write_person_fit(frame_dir, person["pose"], person["betas"], person["trans"], person["vertices"],
                            person["faces"])
    writer.write_object_fit(frame_dir, seq.category, obj["angle"], obj["trans"], obj["vertices"],
                            obj["faces"])
    visibility, v2v = [], []
    for k, view in data["views"].items():
        image, mocap = view["render"], view["mocap"]
        writer.write_view(frame_dir, k, color=image.color, depth=image.depth, person_mask=image.person_mask,
                          obj_mask=image.obj_mask, obj_full=image.obj_full, openpose=view["openpose"],
                          mocap={"pose": mocap.pose, "betas": mocap.betas}, mocap_vertices=mocap.vertices,
                          mocap_faces=person["faces"])
        full = int(image.obj_full.sum())
        visibility.append(float(image.obj_mask.sum() / full) if full else 0.0)
        v2v.append(mocap.v2v)
    placed = data["placement"]
    contact_ok = bool(data["contact_parts"] & scenes.CONTACT_PARTS[seq.mode])
    return FrameResult(seq.name, task.frame_name, placed.penetration, placed.gap, contact_ok, visibility, v2v)


def write_static(config: SynthConfig, plan: DatasetPlan) -> None:
    """Calibrations, templates, sequence infos and the split (everything but the frames)."""
    root = config.out_root
    any_rig = next(iter(plan.rigs.values()))
    for k in range(rig.NUM_KINECTS):
        writer.write_intrinsics(root, k, any_rig.K, any_rig.size, rig.DEPTH_K, rig.DEPTH_SIZE,
                                color_to_depth=rig.color_to_depth())
        # BEHAVE's table describes the depth sensor (the depth pngs are registered to colour).
        writer.write_pointcloud_table(root, k, rig.ray_table(rig.DEPTH_K, rig.DEPTH_SIZE))
    for date, r in plan.rigs.items():
        for k in range(rig.NUM_KINECTS):
            writer.write_config(root, date, k, *r.local_to_world(k))
    for name in CATEGORIES:
        t = build_template(name)
        writer.write_template(root, name, t.vertices, t.faces, t.full_vertices, t.full_faces)
    for seq in plan.sequences:
        writer.write_sequence_info(root, seq.name, list(range(rig.NUM_KINECTS)), seq.gender, seq.category)
    writer.write_split(root, [s.name for s in plan.sequences if s.date != TEST_DATE],
                       [s.name for s in plan.sequences if s.date == TEST_DATE])


def _remove_stale_sequences(root: Path, keep: set[str]) -> None:
    """When regenerating over an earlier chore-synth tree, drop its sequences that this run does not make
    (they would otherwise linger outside split.json). Folders of any other origin are never touched."""
    provenance = root / "provenance.json"
    if not provenance.is_file() or not (root / "sequences").is_dir():
        return
    try:
        earlier = json.loads(provenance.read_text())
    except (OSError, ValueError):
        return
    if earlier.get("config", {}).get("generator") != "chore-synth":
        return
    made_by_us = set(earlier["config"].get("sequence_names", []))
    for folder in (root / "sequences").iterdir():
        if folder.is_dir() and folder.name not in keep and folder.name in made_by_us:
            shutil.rmtree(folder)


def _stats_csv(results: list[FrameResult]) -> str:
    buffer = io.StringIO()
    out = csv.writer(buffer, lineterminator="\n")
    out.writerow(["sequence", "frame", "kinect", "visibility", "mocap_v2v_m", "penetration_m", "gap_m",
                  "contact_ok"])
    for r in sorted(results, key=lambda r: (r.sequence, r.frame)):
        for k, (vis, v2v) in enumerate(zip(r.visibility, r.mocap_v2v, strict=True)):
            out.writerow([r.sequence, r.frame, k, f"{vis:.4f}", f"{v2v:.4f}", f"{r.penetration:.4f}",
                          f"{r.gap:.4f}", int(r.contact_ok)])
    return buffer.getvalue()


def generate(config: SynthConfig, progress: bool | None = None) -> list[FrameResult]:
    """Write a complete synthetic BEHAVE tree to ``config.out_root``; returns the per-frame numbers.

    Raises ``RuntimeError`` naming the frames that failed (after all others are written).
    """
    config.validate()
    plan = plan_dataset(config)
    root = Path(config.out_root).expanduser().resolve()  # absolute: workers may run on other machines
    root.mkdir(parents=True, exist_ok=True)
    _remove_stale_sequences(root, {s.name for s in plan.sequences})
    write_static(config, plan)
    tasks = [FrameTask(root, config.seed, seq, plan.rigs[seq.date], plan.rooms[seq.date], f, config.frames)
             for seq in plan.sequences for f in range(config.frames)]
    results: list[FrameResult] = []
    failures: list[str] = []
    quiet = None if progress is None else not progress
    for index, result in config.execution.map(render_frame, tasks, desc="chore-synth",
                                      unit="frame", disable_progress=quiet):
        if isinstance(result, Exception):
            task = tasks[index]
            failures.append(f"{task.sequence.name}/{task.frame_name}: {type(result).__name__}: {result}")
        else:
            results.append(result)
    write_text_atomic(root / "synth_stats.csv", _stats_csv(results))
    write_provenance(root, {
        "generator": "chore-synth", "sequences": config.sequences, "frames": config.frames,
        "categories": list(config.categories), "image_scale": config.image_scale,
        "body_model": "free", "simulated": ["k*.color.json (OpenPose)", "k*.mocap.json/.ply (FrankMocap)"],
        "sequence_names": [s.name for s in plan.sequences], "execution": config.execution.record(),
    }, {"seed": config.seed})
    if failures:
        raise RuntimeError(f"{len(failures)} frame(s) failed: " + "; ".join(failures[:5]))
    return results

