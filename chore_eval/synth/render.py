"""Ray-cast rendering of a synthetic frame: colour, depth and exact masks for each Kinect view.

One Open3D ``RaycastingScene`` per frame (the toolkit's ray caster, :mod:`chore_eval.geometry.raycast`)
holds the person, the object and a procedural room (floor and walls) in the scene frame; every view
casts one ray per pixel centre from its camera. Directions have unit z in the camera frame, so the hit
distance *is* the depth (metres along the optical axis).
Shading: per-face albedo × (ambient + diffuse·n·l), with hard shadows from one directional light (a
second ray per pixel towards the light, blocked by the person and the object). The full object
silhouette comes from a second scene holding the object alone.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import open3d as o3d

from chore_eval.geometry.raycast import MISS, camera_rays, mesh_scene

#: Geometry ids in the frame scene, in the order they are added.
PERSON, OBJECT, ROOM = 0, 1, 2


@dataclass
class RoomStyle:
    """A procedural room: tiled floor, walls with a band; colours RGB in [0, 1], sizes in metres."""

    floor_a: np.ndarray
    floor_b: np.ndarray
    tile: float
    wall: np.ndarray
    band: np.ndarray
    band_height: float
    half_size: float
    wall_height: float = 2.8


def random_room(rng: np.random.Generator) -> RoomStyle:
    """A random room style (the rig's cameras stand inside ``half_size``)."""
    base = rng.uniform(0.25, 0.8, size=3)
    return RoomStyle(
        floor_a=base, floor_b=np.clip(base * rng.uniform(0.6, 0.9) + rng.normal(0, 0.05, 3), 0, 1),
        tile=float(rng.uniform(0.25, 0.7)), wall=rng.uniform(0.45, 0.95, size=3),
        band=rng.uniform(0.1, 0.7, size=3), band_height=float(rng.uniform(0.1, 1.2)),
        half_size=float(rng.uniform(4.2, 5.5)),
    )


def room_mesh(style: RoomStyle) -> tuple[np.ndarray, np.ndarray]:
    """Floor (y = 0), four walls and the ceiling of the room: (8, 3) vertices, (12, 3) faces."""
    s, h = style.half_size, style.wall_height
    v = np.array([[-s, 0, -s], [s, 0, -s], [s, 0, s], [-s, 0, s],
                  [-s, h, -s], [s, h, -s], [s, h, s], [-s, h, s]], dtype=np.float64)
    f = np.array([[0, 2, 1], [0, 3, 2],  # floor
                  [0, 1, 5], [0, 5, 4], [1, 2, 6], [1, 6, 5], [2, 3, 7], [2, 7, 6], [3, 0, 4], [3, 4, 7],
                  [4, 5, 6], [4, 6, 7]])  # ceiling
    return v, f


def _room_albedo(points: np.ndarray, style: RoomStyle) -> np.ndarray:
    """(N, 3) float32 albedo of room hit points (scene frame): floor tiles, walls with a horizontal band
    and a vertical gradient, ceiling."""
    y = points[:, 1]
    ij = np.floor(points[:, [0, 2]] * np.float32(1.0 / style.tile)).astype(np.int32)
    code = ((ij[:, 0] + ij[:, 1]) & 1).astype(np.int8)  # 0 / 1: the two floor tiles
    code[y >= 1e-3] = 3  # wall
    code[np.abs(y - style.band_height) < 0.08] = 2
    code[y > style.wall_height - 1e-3] = 4  # ceiling
    palette = np.stack([style.floor_a, style.floor_b, style.band, style.wall,
                        0.8 * style.wall + 0.15]).astype(np.float32)
    out = palette[code]
    wall = code == 3
    out[wall] *= (0.85 + 0.15 * y[wall] / style.wall_height)[:, None]
    return out


@dataclass
class FrameScene:
    """The meshes of one frame in the scene frame, with per-face albedo (F, 3) in [0, 1]."""

    person_vertices: np.ndarray
    person_faces: np.ndarray
    person_albedo: np.ndarray
    object_vertices: np.ndarray
    object_faces: np.ndarray
    object_albedo: np.ndarray
    room: RoomStyle
    light_dir: np.ndarray  # (3,) unit vector towards the light, scene frame
    ambient: float = 0.35


@dataclass
class RenderedView:
    """One Kinect view: colour (H, W, 3) uint8 RGB, depth (H, W) float32 metres (0 = no return),
    masks (H, W) bool: visible person, visible object, full (unoccluded) object."""

    color: np.ndarray
    depth: np.ndarray
    person_mask: np.ndarray
    obj_mask: np.ndarray
    obj_full: np.ndarray


class FrameRenderer:
    """Ray-casting renderer of one :class:`FrameScene`; :meth:`render` draws one camera."""

    def __init__(self, frame: FrameScene) -> None:
        self.frame = frame
        room_v, room_f = room_mesh(frame.room)
        self.scene = mesh_scene([(frame.person_vertices, frame.person_faces),
                             (frame.object_vertices, frame.object_faces), (room_v, room_f)])
        self.object_scene = mesh_scene([(frame.object_vertices, frame.object_faces)])
        # Shadows are cast by the person and the object only (the room would block a light from outside).
        self.caster_scene = mesh_scene([(frame.person_vertices, frame.person_faces),
                                    (frame.object_vertices, frame.object_faces)])

    def _object_full(self, rays: np.ndarray, K: np.ndarray, size: tuple[int, int], cam_R: np.ndarray,
                     cam_t: np.ndarray) -> np.ndarray:
        """(H, W) unoccluded object silhouette; only rays inside the object's projected box are cast."""
        w, h = size
        full = np.zeros((h, w), dtype=bool)
        local = (self.frame.object_vertices - cam_t) @ cam_R  # scene → camera
        if (local[:, 2] <= 1e-3).any():  # straddles the camera plane: cast everything
            u0, v0, u1, v1 = 0, 0, w - 1, h - 1
        else:
            uv = local[:, :2] / local[:, 2:3] * K[[0, 1], [0, 1]] + K[[0, 1], [2, 2]]
            u0, v0 = np.floor(uv.min(axis=0)).astype(int) - 1
            u1, v1 = np.ceil(uv.max(axis=0)).astype(int) + 1
            u0, v0, u1, v1 = max(u0, 0), max(v0, 0), min(u1, w - 1), min(v1, h - 1)
            if u0 > u1 or v0 > v1:
                return full
        sub = rays.reshape(h, w, 6)[v0:v1 + 1, u0:u1 + 1].reshape(-1, 6)
        ans = self.object_scene.cast_rays(o3d.core.Tensor(np.ascontiguousarray(sub)))
        full[v0:v1 + 1, u0:u1 + 1] = (ans["geometry_ids"].numpy() != MISS).reshape(v1 - v0 + 1, u1 - u0 + 1)
        return full

    def render(self, K: np.ndarray, size: tuple[int, int], cam_R: np.ndarray, cam_t: np.ndarray,
               rng: np.random.Generator, noise: float = 2.0) -> RenderedView:
        """Render the view of a camera (camera-to-scene ``cam_R``, ``cam_t``; intrinsics ``K``, (W, H))."""
        w, h = size
        rays = camera_rays(K, size, cam_R, cam_t)
        ans = self.scene.cast_rays(o3d.core.Tensor(rays))
        t_hit = ans["t_hit"].numpy()
        geom = ans["geometry_ids"].numpy()
        prim = ans["primitive_ids"].numpy()
        hit = geom != MISS
        depth = np.where(hit, t_hit, 0.0).astype(np.float32)

        # Inside the closed room every ray hits something; skip the gather copies then.
        idx = slice(None) if hit.all() else np.flatnonzero(hit)
        g, p = geom[idx], prim[idx].astype(np.int64)
        normals = ans["primitive_normals"].numpy()[idx]
        d = rays[idx, 3:]
        points = rays[idx, :3] + d * t_hit[idx, None]
        count = len(g)
        albedo = np.empty((count, 3), dtype=np.float32)
        for gid, table in ((PERSON, self.frame.person_albedo), (OBJECT, self.frame.object_albedo)):
            sel = g == gid
            albedo[sel] = table[p[sel]]
        room = g == ROOM
        albedo[room] = _room_albedo(points[room], self.frame.room)

        # Face normals towards the camera, then Lambert + shadow rays towards the light.
        normals *= np.where(np.einsum("ij,ij->i", normals, d) > 0, -1.0, 1.0).astype(np.float32)[:, None]
        light = (self.frame.light_dir / np.linalg.norm(self.frame.light_dir)).astype(np.float32)
        lambert = np.clip(np.einsum("nj,j->n", normals, light), 0.0, 1.0)
        lit = np.flatnonzero(lambert > 0)
        if len(lit):
            shadow = np.empty((len(lit), 6), dtype=np.float32)
            shadow[:, :3] = points[lit] + normals[lit] * 2e-3
            shadow[:, 3:] = light
            blocked = self.caster_scene.test_occlusions(o3d.core.Tensor(shadow)).numpy().astype(bool)
            lambert[lit[blocked]] = 0.0
        shade = self.frame.ambient + (1.0 - self.frame.ambient) * lambert
        color = np.full((h * w, 3), 0.05, dtype=np.float32)
        color[idx] = albedo * shade[:, None]
        image = color.reshape(h, w, 3) * 255.0 + noise * rng.standard_normal((h, w, 3), dtype=np.float32)
        return RenderedView(
            color=np.clip(np.rint(image), 0, 255).astype(np.uint8),
            depth=depth.reshape(h, w),
            person_mask=(geom == PERSON).reshape(h, w),
            obj_mask=(geom == OBJECT).reshape(h, w),
            obj_full=self._object_full(rays, K, size, cam_R, cam_t),
        )
