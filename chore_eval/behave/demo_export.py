"""``chore-eval export-demo-layout``: BEHAVE views written as photos in CHORE's demo layout.

Each selected (frame, view) becomes ``OUT/<sequence>_<frame>/k1.*`` (colour image, person mask, the
visible object mask as ``k1.obj_mask.jpg``, OpenPose, FrankMocap json and ply): what a user with a photo
has, and nothing else (no calibration, no fits), so the toolkit's image path can be checked against the
BEHAVE tree the views came from. Without a transform the files are copied byte for byte. ``scale``
resamples a view; ``person_margin`` crops it to the box of the person and object masks grown by that
fraction of its size on each side (photos of other sizes and shapes, often portrait). ``OUT/export.json``
records per folder its source view and the exact intrinsics of the exported pixels, so a run can be
given the true camera (``--intrinsics``) instead of CHORE's rule.
"""

from __future__ import annotations

import shutil
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from chore_eval.behave.demo_layout import DemoImage, DemoView, mask_union_center, read_demo_view
from chore_eval.behave.errors import BehaveFormatError
from chore_eval.behave.layout import BehaveRoot
from chore_eval.behave.writer import encode_image, write_mesh
from chore_eval.common.atomic import write_bytes_atomic, write_json_atomic
from chore_eval.common.provenance import write_provenance
from chore_eval.geometry.masks import mask_box

__all__ = ["ExportResult", "export_demo_layout", "crop_and_scale", "view_box"]

#: Output file names by view-file kind (CHORE's demo names).
DEMO_NAMES = {"color": "k1.color", "person_mask": "k1.person_mask", "obj_mask": "k1.obj_mask",
              "openpose": "k1.color.json", "mocap_json": "k1.mocap.json", "mocap_ply": "k1.mocap.ply"}


@dataclass
class ExportResult:
    """Folders written and the views that could not be exported (with the reason)."""

    written: list[dict[str, Any]]
    failures: list[dict[str, str]]


def view_box(view: DemoView, margin: float) -> tuple[int, int, int, int]:
    """(x0, y0, x1, y1) pixel box (x1, y1 exclusive) of the masks' union grown by ``margin`` × its size
    on each side, clipped to the image."""
    box = mask_box(view.person_mask | view.obj_mask)
    if box is None:
        raise BehaveFormatError(view.image.file("person_mask"), "bad content", "both masks are empty")
    x0, y0, x1, y1 = box[0], box[1], box[2] + 1, box[3] + 1
    gx, gy = margin * (x1 - x0), margin * (y1 - y0)
    w, h = view.size
    return (max(0, int(x0 - gx)), max(0, int(y0 - gy)), min(w, int(np.ceil(x1 + gx))),
            min(h, int(np.ceil(y1 + gy))))


def crop_and_scale(view: DemoView, K: np.ndarray, box: tuple[int, int, int, int] | None,
                   scale: float) -> tuple[DemoView, np.ndarray]:
    """``view`` cut to ``box`` (x0, y0, x1, y1; None = whole image) and resampled by ``scale``, and the
    intrinsics of the new pixels. Pixel centres follow OpenCV (u' = f·(u − x0 + ½) − ½); colour by area,
    masks by nearest pixel; undetected keypoints (confidence 0) stay zero; the 3D mocap is unchanged."""
    x0, y0, x1, y1 = box if box is not None else (0, 0, *view.size)
    size = (max(1, round((x1 - x0) * scale)), max(1, round((y1 - y0) * scale)))
    fx, fy = size[0] / (x1 - x0), size[1] / (y1 - y0)
    K = np.asarray(K, dtype=np.float64)
    K_new = np.array([[K[0, 0] * fx, 0.0, fx * (K[0, 2] - x0 + 0.5) - 0.5],
                      [0.0, K[1, 1] * fy, fy * (K[1, 2] - y0 + 0.5) - 0.5], [0.0, 0.0, 1.0]])
    openpose = view.openpose.copy()
    seen = openpose[:, 2] > 0
    openpose[seen, 0] = fx * (openpose[seen, 0] - x0 + 0.5) - 0.5
    openpose[seen, 1] = fy * (openpose[seen, 1] - y0 + 0.5) - 0.5

    def cut(image: np.ndarray, interpolation: int) -> np.ndarray:
        return cv2.resize(np.ascontiguousarray(image[y0:y1, x0:x1]), size, interpolation=interpolation)

    masks = [cut(m.astype(np.uint8), cv2.INTER_NEAREST).astype(bool)
             for m in (view.person_mask, view.obj_mask)]
    out = DemoView(image=view.image, color=cut(view.color, cv2.INTER_AREA), person_mask=masks[0],
                   obj_mask=masks[1], openpose=openpose, pose=view.pose, betas=view.betas,
                   mocap_mesh=view.mocap_mesh)
    return out, K_new


def _copy(view: DemoView, folder: Path) -> None:
    for kind, name in DEMO_NAMES.items():
        source = view.image.file(kind)
        if kind == "mocap_ply" and not source.exists():
            continue
        if kind in ("color", "person_mask", "obj_mask"):
            name += source.suffix.lower()
        target = folder / name
        tmp = target.with_name(f".{target.name}.tmp")
        shutil.copyfile(source, tmp)
        tmp.replace(target)


def _write(view: DemoView, folder: Path) -> None:
    write_bytes_atomic(folder / "k1.color.jpg", encode_image(view.color, ".jpg", 95))
    for kind in ("person_mask", "obj_mask"):
        grey = np.where(getattr(view, kind), 255, 0).astype(np.uint8)
        write_bytes_atomic(folder / f"{DEMO_NAMES[kind]}.png", encode_image(grey, ".png"))
    write_json_atomic(folder / DEMO_NAMES["openpose"], {"body_joints": view.openpose.reshape(-1).tolist()})
    write_json_atomic(folder / DEMO_NAMES["mocap_json"],
                      {"pose": view.pose.tolist(), "betas": view.betas.tolist()})
    if view.mocap_mesh is not None:
        write_mesh(folder / DEMO_NAMES["mocap_ply"], *view.mocap_mesh)


def export_demo_layout(gt_root: str | Path, out: str | Path, split: str = "test", kinect: int = 1,
                       scale: float = 1.0, person_margin: float | None = None) -> ExportResult:
    """Write every frame of ``split`` seen by Kinect ``kinect`` as an image folder under ``out`` (see the
    module docstring); a view that cannot be read is recorded and skipped."""
    root = BehaveRoot(gt_root)
    if split != "all" and not root.split():
        raise ValueError(f"{root.path}: no split.json, so no '{split}' split; use --split all")
    out = Path(out)
    result = ExportResult(written=[], failures=[])
    for seq in root.sequences():
        if (split != "all" and seq.split != split) or kinect not in seq.kinects:
            continue
        for frame in seq.frames():
            name = f"{seq.name}_{frame.name}"
            try:
                view = read_demo_view(DemoImage(name, frame.path, kinect))
                K = root.calibration(seq, kinect).color_K_for(view.size)
                transformed = scale != 1.0 or person_margin is not None
                if transformed:
                    box = None if person_margin is None else view_box(view, person_margin)
                    view, K = crop_and_scale(view, K, box, scale)
                folder = out / name
                folder.mkdir(parents=True, exist_ok=True)
                (_write if transformed else _copy)(view, folder)
            except BehaveFormatError as exc:
                result.failures.append({"sequence": seq.name, "frame": frame.name,
                                        "reason": exc.reason(root.path)})
                continue
            center = mask_union_center(view.person_mask, view.obj_mask)
            result.written.append({
                "folder": name, "sequence": seq.name, "frame": frame.name, "kinect": kinect,
                "category": seq.object, "gender": seq.gender, "image_size": list(view.size),
                "intrinsics": [float(K[0, 0]), float(K[1, 1]), float(K[0, 2]), float(K[1, 2])],
                "box_center": None if center is None else list(center),
            })
    config = {"source": str(root.path), "split": split, "kinect": kinect, "scale": scale,
              "person_margin": person_margin}
    write_json_atomic(out / "export.json", {**config, "views": result.written, "failures": result.failures})
    write_provenance(out, config)
    return result

