"""Object templates and BEHAVE's object pose convention.

The simplified template (``objects/<name>/<name>_f1000.ply`` with a few naming exceptions) is loaded
without reordering vertices; a fit (axis-angle ``angle``, translation ``trans``) poses it as
v' = R(angle)·(v − c) + trans, where c is the mean of the template's vertices.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import trimesh

from chore_eval.behave.errors import BehaveFormatError
from chore_eval.behave.readers import read_mesh
from chore_eval.geometry.rotations import axis_angle_to_matrix

__all__ = [
    "BEHAVE_OBJECTS", "SIMPLIFIED_TEMPLATE_FILES", "simplified_template_file", "template_paths",
    "ObjectTemplate", "pose_object", "load_template", "template_files", "BuiltinTemplates", "TemplateLibrary",
]

BEHAVE_OBJECTS = (
    "backpack", "basketball", "boxlarge", "boxlong", "boxmedium", "boxsmall", "boxtiny", "chairblack",
    "chairwood", "keyboard", "monitor", "plasticcontainer", "stool", "suitcase", "tablesmall",
    "tablesquare", "toolbox", "trashbin", "yogaball", "yogamat",
)

#: BEHAVE's exceptions to the ``<name>_f1000.ply`` rule for simplified templates.
SIMPLIFIED_TEMPLATE_FILES = {
    "chairblack": "chairblack_f2500.ply",
    "chairwood": "chairwood_f2500.ply",
    "tablesquare": "tablesquare_f2000.ply",
    "monitor": "monitor_closed_f1000.ply",
}


def simplified_template_file(name: str) -> str:
    """File name of the simplified template of object ``name`` (e.g. ``boxlarge_f1000.ply``)."""
    return SIMPLIFIED_TEMPLATE_FILES.get(name, f"{name}_f1000.ply")


def template_paths(root: str | Path, name: str) -> tuple[Path, Path]:
    """(simplified .ply, full .obj) paths of object ``name`` under ``root/objects``.

    When the canonical simplified file is absent, a single ``<name>*_f<N>.ply`` in the folder is used
    (other simplification levels); the returned paths may not exist.
    """
    return template_files(Path(root) / "objects", name)


def template_files(objects_dir: str | Path, name: str) -> tuple[Path, Path]:
    """:func:`template_paths` in a folder laid out like BEHAVE's ``objects/`` (``<name>/<name>_f1000.ply``
    and so on)."""
    folder = Path(objects_dir) / name
    simplified = folder / simplified_template_file(name)
    if not simplified.is_file() and folder.is_dir():
        others = sorted(folder.glob(f"{name}*_f*.ply"))
        if len(others) == 1:
            simplified = others[0]
    full = folder / f"{name}.obj"
    if not full.is_file():
        stem = simplified.name.rsplit("_f", 1)[0]
        if (folder / f"{stem}.obj").is_file():
            full = folder / f"{stem}.obj"
    return simplified, full


def pose_object(vertices: np.ndarray, angle: np.ndarray, trans: np.ndarray) -> np.ndarray:
    """Pose (V, 3) template vertices with a BEHAVE fit: R(angle)·(v − mean(v)) + trans → (V, 3) metres."""
    vertices = np.asarray(vertices, dtype=np.float64)
    R = axis_angle_to_matrix(np.asarray(angle, dtype=np.float64).reshape(3))
    return (vertices - vertices.mean(axis=0)) @ R.T + np.asarray(trans, dtype=np.float64).reshape(3)


@dataclass(eq=False)
class ObjectTemplate:
    """A simplified object template: vertices (V, 3) metres in the object's own frame, faces (F, 3)."""

    name: str
    vertices: np.ndarray
    faces: np.ndarray
    path: Path | None = None
    center: np.ndarray = field(init=False)

    def __post_init__(self) -> None:
        self.vertices = np.asarray(self.vertices, dtype=np.float64)
        self.faces = np.asarray(self.faces, dtype=np.int64)
        self.center = self.vertices.mean(axis=0)

    def posed(self, angle: np.ndarray, trans: np.ndarray) -> np.ndarray:
        """Vertices (V, 3) posed by a fit: R(angle)·(v − center) + trans (same frame as ``trans``)."""
        return pose_object(self.vertices, angle, trans)

    @property
    def centred(self) -> np.ndarray:
        """(V, 3) vertices minus their mean: what BEHAVE's (and a prediction's) object pose acts on."""
        return self.vertices - self.center

    @property
    def closed(self) -> bool:
        """Whether the mesh is watertight, consistently wound and outward facing (positive volume): a
        renderer may then cull back faces."""
        mesh = trimesh.Trimesh(self.vertices, self.faces, process=False)
        return bool(mesh.is_watertight and mesh.is_winding_consistent and mesh.volume > 0)


def load_template(root: str | Path, name: str) -> ObjectTemplate:
    """Load the simplified template of object ``name`` from a BEHAVE root."""
    simplified, _ = template_paths(root, name)
    if not simplified.is_file():
        raise BehaveFormatError(simplified, "missing", f"no template for object '{name}'")
    vertices, faces = read_mesh(simplified)
    return ObjectTemplate(name=name, vertices=vertices, faces=faces, path=simplified)


@dataclass(frozen=True)
class BuiltinTemplates:
    """Templates a :class:`TemplateLibrary` serves when it has no folder: ``names`` the categories it
    knows, ``build(name)`` the (V, 3) vertices (metres) and (F, 3) faces of one of them. The toolkit's
    procedural ones are :data:`chore_eval.synth.procedural.PROCEDURAL_TEMPLATES`."""

    names: tuple[str, ...]
    build: Callable[[str], tuple[np.ndarray, np.ndarray]]


class TemplateLibrary:
    """Templates by category for photos outside a BEHAVE tree: from ``folder`` when given (BEHAVE's
    ``objects/`` layout: ``folder/<name>/<name>_f1000.ply``; a folder holding ``objects/`` is accepted
    too), else from ``builtin`` (e.g. the toolkit's procedural templates, the ones ``chore-synth``
    writes). ValueError when neither is given."""

    def __init__(self, folder: str | Path | None = None, builtin: BuiltinTemplates | None = None) -> None:
        if folder is None and builtin is None:
            raise ValueError("a template library needs a templates folder or built-in templates")
        self.builtin = builtin
        self.folder = None if folder is None else Path(folder).expanduser().resolve()
        if self.folder is not None:
            if not self.folder.is_dir():
                raise BehaveFormatError(self.folder, "missing", "no such templates folder")
            if (self.folder / "objects").is_dir():
                self.folder = self.folder / "objects"
        self._cache: dict[str, ObjectTemplate] = {}

    def template(self, name: str) -> ObjectTemplate:
        """The simplified template of ``name`` (cached); ValueError naming the choices when unknown."""
        if name not in self._cache:
            if self.folder is not None:
                simplified, _ = template_files(self.folder, name)
                if not simplified.is_file():
                    known = sorted(p.name for p in self.folder.iterdir() if p.is_dir())
                    raise ValueError(f"unknown object category '{name}': no template {simplified} "
                                     f"(categories in {self.folder}: {', '.join(known) or 'none'})")
                vertices, faces = read_mesh(simplified)
                self._cache[name] = ObjectTemplate(name=name, vertices=vertices, faces=faces, path=simplified)
            else:
                if name not in self.builtin.names:
                    raise ValueError(f"unknown object category '{name}': the toolkit's templates are "
                                     f"{', '.join(self.builtin.names)} (give --templates for others)")
                vertices, faces = self.builtin.build(name)
                self._cache[name] = ObjectTemplate(name=name, vertices=vertices, faces=faces)
        return self._cache[name]
