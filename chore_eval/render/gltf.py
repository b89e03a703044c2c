"""3D scene files of a view: a binary glTF (``scene.glb``, written by trimesh) that any glTF viewer opens.

Layout of the node tree::

    opencv_camera                (matrix diag(1, −1, −1): the view's camera frame, turned to glTF's y up)
      prediction/human           the predicted body mesh        (material: the method's human colour)
      prediction/object          the predicted object mesh      (the method's colour)
      prediction/contacts        a 1 cm sphere per contact point (BEHAVE's 2 cm rule)
      gt/human, gt/object, gt/contacts   the same for the ground truth, when given

Vertex positions are stored as they are in the toolkit (metres, the view's OpenCV colour camera frame:
x right, y down, z forward, vertex order kept), so a mesh read from the file equals the prediction's;
only the parent node's matrix turns the scene upright for viewers. Materials are unlit-looking PBR
(metallic 0, roughness 0.8), double-sided because template winding is not guaranteed.
"""

from __future__ import annotations

import io
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from chore_eval.common.atomic import write_bytes_atomic
from chore_eval.metrics import Reconstruction
from chore_eval.render.colors import RGB, Palette

#: Name of the scene's root node, whose matrix turns the OpenCV camera frame upright for viewers.
ROOT_NODE = "opencv_camera"
#: OpenCV camera frame (y down, z forward) → glTF (y up, the viewer looking along −z).
OPENCV_TO_GLTF = np.diag([1.0, -1.0, -1.0, 1.0])
CONTACT_RADIUS = 0.01  # metres
_SPHERE_SUBDIVISIONS = 1  # 42 vertices, 80 faces per sphere


@dataclass
class SceneMesh:
    """One named triangle mesh of a scene: vertices (V, 3) metres (camera frame), faces (F, 3), RGB."""

    name: str
    vertices: np.ndarray
    faces: np.ndarray
    color: RGB


def spheres(points: np.ndarray, radius: float = CONTACT_RADIUS) -> tuple[np.ndarray, np.ndarray]:
    """One icosphere (42 vertices, 80 faces) of ``radius`` metres around each of the (N, 3) points,
    merged into one mesh: ((42·N, 3) vertices, (80·N, 3) faces)."""
    import trimesh

    unit = trimesh.creation.icosphere(subdivisions=_SPHERE_SUBDIVISIONS, radius=radius)
    points = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    nv, nf = len(unit.vertices), len(unit.faces)
    vertices = (points[:, None, :] + unit.vertices[None]).reshape(-1, 3)
    faces = (unit.faces[None] + (np.arange(len(points)) * nv)[:, None, None]).reshape(-1, 3)
    return vertices, faces.astype(np.int64).reshape(len(points) * nf, 3)


def reconstruction_meshes(prefix: str, recon: Reconstruction, palette: Palette,
                          contacts: np.ndarray | None = None) -> list[SceneMesh]:
    """The named meshes of one reconstruction: ``<prefix>/human``, ``/object``, ``/contacts``."""
    out = [SceneMesh(f"{prefix}/human", recon.body_vertices, recon.body_faces, palette.human)]
    if recon.object_vertices is not None:
        out.append(SceneMesh(f"{prefix}/object", recon.object_vertices, recon.object_faces, palette.object))
    if contacts is not None and len(contacts):
        out.append(SceneMesh(f"{prefix}/contacts", *spheres(contacts), palette.contact))
    return out


def scene_glb(meshes: list[SceneMesh]) -> bytes:
    """The binary glTF of ``meshes`` under the :data:`ROOT_NODE` (see the module docstring)."""
    import trimesh
    from trimesh.visual.material import PBRMaterial

    scene = trimesh.Scene(base_frame="world")
    scene.graph.update(frame_from="world", frame_to=ROOT_NODE, matrix=OPENCV_TO_GLTF)
    for mesh in meshes:
        tm = trimesh.Trimesh(np.asarray(mesh.vertices, dtype=np.float64), np.asarray(mesh.faces),
                             process=False)
        rgba = [int(round(255 * c)) for c in mesh.color] + [255]
        tm.visual = trimesh.visual.TextureVisuals(material=PBRMaterial(
            name=mesh.name, baseColorFactor=rgba, metallicFactor=0.0, roughnessFactor=0.8, doubleSided=True))
        scene.add_geometry(tm, node_name=mesh.name, geom_name=mesh.name, parent_node_name=ROOT_NODE)
    return scene.export(file_type="glb")


def write_scene_glb(path: str | Path, meshes: list[SceneMesh]) -> Path:
    """Write :func:`scene_glb` to ``path`` atomically; returns the path."""
    write_bytes_atomic(path, scene_glb(meshes))
    return Path(path)


def read_scene_glb(path: str | Path) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """{node name: (vertices, faces)} of a ``.glb`` written by :func:`write_scene_glb` (vertices as stored,
    i.e. in the camera frame)."""
    import trimesh

    scene = trimesh.load(io.BytesIO(Path(path).read_bytes()), file_type="glb", process=False)
    out = {}
    for node in scene.graph.nodes_geometry:
        _, geometry = scene.graph[node]
        mesh = scene.geometry[geometry]
        out[node] = (np.asarray(mesh.vertices), np.asarray(mesh.faces))
    return out
