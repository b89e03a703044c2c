"""Pictures of a reconstruction: an overlay on the input image and a side view (pure: arrays in, arrays out).

Both are ray cast (:mod:`chore_eval.geometry.raycast`) with a head light: each hit pixel gets its mesh's
colour × (ambient + ``(1 − ambient)·|n·d|``), n the face normal, d the unit ray direction. The overlay
blends the shaded human and object over the image with a fixed opacity, so the photo stays visible
through them; the side view shows the same meshes turned 90° about the vertical (camera y) axis through
the centre of the prediction's bounding box, seen from the camera's right (the camera is on the left of
the picture, depth grows to the right) and framed to fit, on a plain background. Contact points (object
surface points within 2 cm of the body, BEHAVE's rule) are marked as dots where they are not hidden.

Images are (H, W, 3) uint8 RGB; meshes are :class:`~chore_eval.metrics.Reconstruction` objects in the
view's colour camera frame (metres, x right, y down, z forward); ``K`` are the (3, 3) intrinsics of the
picture's pixels.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import cv2
import numpy as np

from chore_eval.geometry.camera import project, scale_intrinsics
from chore_eval.geometry.raycast import MISS, camera_directions, cast_pixels, mesh_scene
from chore_eval.geometry.sampling import sample_surface
from chore_eval.metrics import Reconstruction
from chore_eval.metrics.contacts import CONTACT_THRESHOLD, contact_mask
from chore_eval.render.colors import Palette

AMBIENT = 0.35
OVERLAY_OPACITY = 0.7
SIDE_BACKGROUND = (0.94, 0.94, 0.94)
#: Labels of ``Rendering.label``.
NOTHING, HUMAN, OBJECT = 0, 1, 2
#: Object surface samples tested for contact in a picture.
CONTACT_SAMPLES = 2000
#: A contact point is drawn when it is at most this far behind the visible surface (metres).
CONTACT_VISIBLE_SLACK = 0.02
#: Fraction of the shorter image side the side view's scene may fill (half-extent).
SIDE_FILL = 0.45


@dataclass
class Rendering:
    """Ray-cast meshes: ``color`` (H, W, 3) float32 shaded RGB in [0, 1] (0 where nothing was hit),
    ``label`` (H, W) uint8 (:data:`NOTHING`, :data:`HUMAN`, :data:`OBJECT`), ``depth`` (H, W) float32
    metres (inf where nothing was hit)."""

    color: np.ndarray
    label: np.ndarray
    depth: np.ndarray


def picture_size(size: tuple[int, int], max_side: int | None) -> tuple[tuple[int, int], float]:
    """((W', H'), factor): ``size`` (W, H) shrunk so that its longer side is at most ``max_side``."""
    w, h = size
    if max_side is None or max(w, h) <= max_side:
        return (int(w), int(h)), 1.0
    factor = max_side / max(w, h)
    return (max(1, round(w * factor)), max(1, round(h * factor))), factor


def resize_view(image: np.ndarray, K: np.ndarray, max_side: int | None) -> tuple[np.ndarray, np.ndarray]:
    """(image, K) shrunk to at most ``max_side`` pixels on the longer side (area filter), K to match."""
    (w, h), factor = picture_size((image.shape[1], image.shape[0]), max_side)
    if factor == 1.0:
        return image, np.asarray(K, dtype=np.float64)
    small = cv2.resize(image, (w, h), interpolation=cv2.INTER_AREA)
    return small, scale_intrinsics(K, w / image.shape[1])


def _meshes(recon: Reconstruction) -> list[tuple[int, np.ndarray, np.ndarray]]:
    out = [(HUMAN, recon.body_vertices, recon.body_faces)]
    if recon.object_vertices is not None:
        out.append((OBJECT, recon.object_vertices, recon.object_faces))
    return out


def render_reconstruction(recon: Reconstruction, K: np.ndarray, size: tuple[int, int],
                          palette: Palette) -> Rendering:
    """Ray cast the human and object of ``recon`` (camera frame) into a (W, H) = ``size`` picture."""
    w, h = size
    meshes = _meshes(recon)
    hits = cast_pixels(mesh_scene([(v, f) for _, v, f in meshes]), K, size)
    label = np.zeros((h, w), dtype=np.uint8)
    color = np.zeros((h, w, 3), dtype=np.float32)
    hit = hits.hit
    if hit.any():
        ids = hits.geometry[hit].astype(np.int64)
        labels = np.array([lab for lab, _, _ in meshes], dtype=np.uint8)
        albedo_by_label = {HUMAN: palette.human, OBJECT: palette.object}
        albedo = np.array([albedo_by_label[lab] for lab, _, _ in meshes], dtype=np.float32)
        d = camera_directions(K, size).reshape(h, w, 3)[hit]
        cos = np.abs(np.einsum("ij,ij->i", hits.normal[hit], d)) / np.linalg.norm(d, axis=1)
        label[hit] = labels[ids]
        color[hit] = albedo[ids] * (AMBIENT + (1.0 - AMBIENT) * cos)[:, None]
    depth = np.where(hits.geometry != MISS, hits.depth, np.inf).astype(np.float32)
    return Rendering(color=color, label=label, depth=depth)


def contact_points(recon: Reconstruction, rng: np.random.Generator, count: int = CONTACT_SAMPLES,
                   threshold: float = CONTACT_THRESHOLD) -> np.ndarray:
    """(N, 3) object surface points (of ``count`` area-weighted samples) whose signed distance to the
    body is below ``threshold`` (BEHAVE's contact rule); (0, 3) without an object."""
    if recon.object_vertices is None:
        return np.zeros((0, 3))
    points, _ = sample_surface(recon.object_vertices, recon.object_faces, count, rng)
    return points[contact_mask(recon.body_vertices, recon.body_faces, points, threshold)]


def _to_uint8(color: np.ndarray) -> np.ndarray:
    return np.clip(np.rint(color * 255.0), 0, 255).astype(np.uint8)


def draw_contacts(picture: np.ndarray, K: np.ndarray, points: np.ndarray, depth: np.ndarray,
                  color: Sequence[float]) -> np.ndarray:
    """Mark the (N, 3) camera-frame ``points`` that are not hidden (at most
    :data:`CONTACT_VISIBLE_SLACK` behind ``depth``) as filled dots with a dark rim, in place."""
    points = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    points = points[points[:, 2] > 1e-6]
    if not len(points):
        return picture
    h, w = depth.shape
    uv = project(points, np.asarray(K, dtype=np.float64))
    px = np.rint(uv).astype(np.int64)
    inside = (px[:, 0] >= 0) & (px[:, 0] < w) & (px[:, 1] >= 0) & (px[:, 1] < h)
    px, z = px[inside], points[inside, 2]
    visible = z <= depth[px[:, 1], px[:, 0]] + CONTACT_VISIBLE_SLACK
    radius = max(2, round(min(h, w) / 160))
    fill = tuple(int(round(c * 255)) for c in color)
    for u, v in px[visible]:
        cv2.circle(picture, (int(u), int(v)), radius + 1, (40, 40, 40), -1, lineType=cv2.LINE_8)
        cv2.circle(picture, (int(u), int(v)), radius, fill, -1, lineType=cv2.LINE_8)
    return picture


def overlay_picture(image: np.ndarray, K: np.ndarray, recon: Reconstruction, palette: Palette,
                    contacts: np.ndarray | None = None, opacity: float = OVERLAY_OPACITY) -> np.ndarray:
    """``recon`` drawn over ``image`` (H, W, 3) uint8 seen through ``K``: shaded human and object at
    ``opacity``, contact points marked. Returns a new (H, W, 3) uint8 image."""
    h, w = image.shape[:2]
    rendering = render_reconstruction(recon, K, (w, h), palette)
    alpha = (rendering.label != NOTHING).astype(np.float32)[..., None] * np.float32(opacity)
    blended = image.astype(np.float32) / 255.0 * (1.0 - alpha) + rendering.color * alpha
    picture = _to_uint8(blended)
    if contacts is not None:
        draw_contacts(picture, K, contacts, rendering.depth, palette.contact)
    return picture


@dataclass(frozen=True)
class SideCamera:
    """The side view: camera-frame points p map to R·(p − center) + (0, 0, distance), seen through ``K``
    (same focal lengths as the overlay, principal point at the picture centre)."""

    R: np.ndarray
    center: np.ndarray
    distance: float
    K: np.ndarray

    def apply(self, points: np.ndarray) -> np.ndarray:
        """(N, 3) camera-frame points in the side camera's frame."""
        p = np.asarray(points, dtype=np.float64).reshape(-1, 3)
        return (p - self.center) @ self.R.T + np.array([0.0, 0.0, self.distance])

    def reconstruction(self, recon: Reconstruction) -> Reconstruction:
        """``recon``'s meshes moved into the side camera's frame."""
        return Reconstruction(
            body_vertices=self.apply(recon.body_vertices), body_faces=recon.body_faces,
            object_vertices=None if recon.object_vertices is None else self.apply(recon.object_vertices),
            object_faces=recon.object_faces)


#: 90° about the camera's y axis: the side camera looks along −x (it stands on the camera's right).
SIDE_ROTATION = np.array([[0.0, 0.0, 1.0], [0.0, 1.0, 0.0], [-1.0, 0.0, 0.0]])


def side_camera(recon: Reconstruction, K: np.ndarray, size: tuple[int, int],
                framed: Sequence[Reconstruction] = ()) -> SideCamera:
    """The side view of ``recon``: turned about the vertical axis through its bounding-box centre and seen
    from the distance at which the sphere around that centre holding ``recon`` and every reconstruction
    in ``framed`` (e.g. the GT shown beside it) fills :data:`SIDE_FILL` of the picture."""
    own = np.concatenate([v for _, v, _ in _meshes(recon)])
    center = 0.5 * (own.min(axis=0) + own.max(axis=0))
    every = np.concatenate([own] + [v for r in framed for _, v, _ in _meshes(r)])
    radius = float(np.linalg.norm(every - center, axis=1).max())
    w, h = size
    K = np.asarray(K, dtype=np.float64)
    half_angle = SIDE_FILL * min(w / K[0, 0], h / K[1, 1])  # tan of the half field the scene may fill
    distance = radius * float(np.sqrt(1.0 + 1.0 / half_angle**2))
    K_side = np.array([[K[0, 0], 0.0, (w - 1) / 2.0], [0.0, K[1, 1], (h - 1) / 2.0], [0.0, 0.0, 1.0]])
    return SideCamera(R=SIDE_ROTATION, center=center, distance=distance, K=K_side)


def side_picture(recon: Reconstruction, camera: SideCamera, size: tuple[int, int], palette: Palette,
                 contacts: np.ndarray | None = None) -> np.ndarray:
    """``recon`` (camera frame) seen by the side ``camera`` on a plain background: (H, W, 3) uint8."""
    rendering = render_reconstruction(camera.reconstruction(recon), camera.K, size, palette)
    background = np.array(SIDE_BACKGROUND, dtype=np.float32)
    color = np.where((rendering.label != NOTHING)[..., None], rendering.color, background)
    picture = _to_uint8(color)
    if contacts is not None and len(contacts):
        draw_contacts(picture, camera.K, camera.apply(contacts), rendering.depth, palette.contact)
    return picture


def label_tile(picture: np.ndarray, text: str) -> np.ndarray:
    """A copy of ``picture`` with ``text`` written in its top-left corner on a dark band."""
    out = picture.copy()
    scale = max(0.35, min(out.shape[:2]) / 700)
    thickness = 1 if scale < 0.8 else 2
    (tw, th), base = cv2.getTextSize(text, cv2.FONT_HERSHEY_SIMPLEX, scale, thickness)
    pad = max(2, th // 3)
    band = out[: th + base + 2 * pad, : tw + 2 * pad]
    band[:] = (band * 0.35).astype(np.uint8)
    cv2.putText(out, text, (pad, pad + th), cv2.FONT_HERSHEY_SIMPLEX, scale, (255, 255, 255), thickness,
                cv2.LINE_AA)
    return out


def grid(tiles: Sequence[np.ndarray], columns: int) -> np.ndarray:
    """Tiles of one size (H, W, 3) in rows of ``columns`` (missing cells white)."""
    h, w = tiles[0].shape[:2]
    rows = -(-len(tiles) // columns)
    out = np.full((rows * h, columns * w, 3), 255, dtype=np.uint8)
    for i, tile in enumerate(tiles):
        r, c = divmod(i, columns)
        out[r * h:(r + 1) * h, c * w:(c + 1) * w] = tile
    return out
