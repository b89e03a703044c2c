"""Procedural templates for the 20 BEHAVE object categories, with metric sizes close to the real objects.

Each template is built from closed, non-overlapping primitive parts (boxes, cylinders, spheres), so
the concatenated mesh is watertight and its inside/outside test (ray parity) is exact. Canonical
frame: metres, y up, the object's front towards +z, its lowest point on y = 0. Every face carries
the id of the part it belongs to (a chair has a seat, legs and a back), which the renderer colours
and the baseline's part heuristics can use.

Two resolutions per category: the simplified mesh (BEHAVE's ``_f1000.ply``-style file, face count near
the number in its name) and the full mesh (the ``.obj``), the same shape tessellated finer.
"""

from __future__ import annotations

import functools
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import trimesh

from chore_eval.behave.templates import BEHAVE_OBJECTS, BuiltinTemplates, TemplateLibrary

#: The 20 BEHAVE categories, sorted: the procedural templates there are.
CATEGORIES: tuple[str, ...] = BEHAVE_OBJECTS

#: Face counts of BEHAVE's simplified templates (the number in the file name).
SIMPLIFIED_FACES: dict[str, int] = {"chairblack": 2500, "chairwood": 2500, "tablesquare": 2000}

#: Outer sizes (width x, height y, depth z) in metres of BEHAVE's five boxes.
BOX_SIZES: dict[str, tuple[float, float, float]] = {
    "boxlarge": (0.60, 0.42, 0.40),
    "boxlong": (0.80, 0.22, 0.25),
    "boxmedium": (0.45, 0.33, 0.32),
    "boxsmall": (0.34, 0.25, 0.26),
    "boxtiny": (0.22, 0.14, 0.17),
}


@dataclass
class Template:
    """One object template in its canonical frame (metres, y up, bottom on y = 0).

    ``vertices`` (V, 3) / ``faces`` (F, 3) are the simplified mesh, ``face_parts`` (F,) the part index
    of each face into ``part_names``; ``full_*`` the same for the full-resolution mesh.
    ``part_colors`` (P, 3) float RGB in [0, 1] is the default colour of each part.
    """

    name: str
    vertices: np.ndarray
    faces: np.ndarray
    face_parts: np.ndarray
    full_vertices: np.ndarray
    full_faces: np.ndarray
    full_face_parts: np.ndarray
    part_names: tuple[str, ...]
    part_colors: np.ndarray
    extents: np.ndarray = field(init=False)

    def __post_init__(self) -> None:
        self.extents = self.vertices.max(axis=0) - self.vertices.min(axis=0)


@dataclass
class _Part:
    name: str
    kind: str  # "box" | "cylinder" | "sphere"
    size: tuple[float, ...]  # box: (x, y, z) extents; cylinder: (radius, length); sphere: (radius,)
    center: tuple[float, float, float]
    axis: str = "y"  # cylinder axis
    color: tuple[float, float, float] = (0.5, 0.5, 0.5)
    tilt_x_deg: float = 0.0  # rotation about the part's own x axis (a reclined chair back)
    yaw: float = 0.0  # rotation about y through the part centre (the spokes of a five-star base)


def _part_mesh(part: _Part, detail: float) -> trimesh.Trimesh:
    """Closed mesh of one part; ``detail`` is the target edge length in metres (smaller = finer)."""
    if part.kind == "box":
        mesh = trimesh.creation.box(extents=part.size)
        v, f = trimesh.remesh.subdivide_to_size(mesh.vertices, mesh.faces, max_edge=detail, max_iter=12)
        mesh = trimesh.Trimesh(v, f, process=True)
    elif part.kind == "cylinder":
        radius, length = part.size
        sections = int(np.clip(np.ceil(2 * np.pi * radius / detail), 8, 128))
        mesh = trimesh.creation.cylinder(radius=radius, height=length, sections=sections)
        v, f = trimesh.remesh.subdivide_to_size(mesh.vertices, mesh.faces, max_edge=max(detail, length / 8),
                                                max_iter=8)
        mesh = trimesh.Trimesh(v, f, process=True)
        if part.axis == "y":
            mesh.apply_transform(trimesh.transformations.rotation_matrix(np.pi / 2, [1, 0, 0]))
        elif part.axis == "x":
            mesh.apply_transform(trimesh.transformations.rotation_matrix(np.pi / 2, [0, 1, 0]))
    elif part.kind == "sphere":
        (radius,) = part.size
        # icosphere edge ≈ 1.1·r / 2^s; pick the subdivision level that meets the detail.
        level = int(np.clip(np.ceil(np.log2(max(1.0, 1.1 * radius / detail))), 1, 6))
        mesh = trimesh.creation.icosphere(subdivisions=level, radius=radius)
    else:  # pragma: no cover - programming error
        raise ValueError(f"unknown part kind {part.kind!r}")
    if part.tilt_x_deg:
        mesh.apply_transform(trimesh.transformations.rotation_matrix(np.radians(part.tilt_x_deg), [1, 0, 0]))
    if part.yaw:
        mesh.apply_transform(trimesh.transformations.rotation_matrix(part.yaw, [0, 1, 0]))
    mesh.apply_translation(part.center)
    return mesh


def _legs(width: float, depth: float, height: float, thickness: float, inset: float, color, round_: bool
          ) -> list[_Part]:
    parts = []
    for i, (sx, sz) in enumerate([(-1, -1), (1, -1), (-1, 1), (1, 1)]):
        center = (sx * (width / 2 - inset), height / 2, sz * (depth / 2 - inset))
        if round_:
            parts.append(_Part(f"leg{i}", "cylinder", (thickness / 2, height), center, "y", color))
        else:
            parts.append(_Part(f"leg{i}", "box", (thickness, height, thickness), center, color=color))
    return parts


# Part lists per category. Parts touch but never overlap (legs end where the seat starts).
def _box_parts(name: str) -> list[_Part]:
    w, h, d = BOX_SIZES[name]
    return [_Part("box", "box", (w, h, d), (0, h / 2, 0), color=(0.72, 0.55, 0.36))]


def _chairwood() -> list[_Part]:
    wood = (0.55, 0.36, 0.20)
    seat_h, seat_t, w, d = 0.45, 0.03, 0.42, 0.42
    parts = _legs(w, d, seat_h - seat_t, 0.035, 0.03, wood, round_=False)
    parts.append(_Part("seat", "box", (w, seat_t, d), (0, seat_h - seat_t / 2, 0), color=wood))
    back_h = 0.42
    for i, sx in enumerate((-1, 1)):
        parts.append(_Part(f"backpost{i}", "box", (0.035, back_h, 0.035),
                           (sx * (w / 2 - 0.03), seat_h + back_h / 2, -d / 2 + 0.03), color=wood))
    parts.append(_Part("backrest", "box", (w, 0.12, 0.025),
                       (0, seat_h + back_h + 0.06, -d / 2 + 0.03), color=wood))
    return parts


def _chairblack() -> list[_Part]:
    black, grey = (0.08, 0.08, 0.09), (0.25, 0.25, 0.27)
    parts = []
    # Five-star base: five spokes around a hub, five wheels under the spoke ends.
    wheel_r, spoke_y = 0.03, 0.08
    for i in range(5):
        a = 2 * np.pi * i / 5
        length = 0.26
        c = (np.sin(a) * (0.05 + length / 2), spoke_y, np.cos(a) * (0.05 + length / 2))
        parts.append(_Part(f"spoke{i}", "box", (0.035, 0.03, length), c, color=grey, yaw=a))
        parts.append(_Part(f"wheel{i}", "sphere", (wheel_r,),
                           (np.sin(a) * 0.29, wheel_r, np.cos(a) * 0.29), color=black))
    parts.append(_Part("hub", "cylinder", (0.05, 0.03), (0, spoke_y, 0), "y", grey))
    seat_h = 0.50
    parts.append(_Part("column", "cylinder", (0.025, seat_h - 0.07 - spoke_y - 0.015),
                       (0, (spoke_y + 0.015 + seat_h - 0.07) / 2, 0), "y", grey))
    parts.append(_Part("seat", "box", (0.50, 0.07, 0.48), (0, seat_h - 0.035, 0), color=black))
    parts.append(_Part("backpost", "box", (0.06, 0.10, 0.03), (0, seat_h + 0.05, -0.225), color=grey))
    parts.append(_Part("backrest", "box", (0.46, 0.50, 0.06), (0, seat_h + 0.105 + 0.25, -0.225),
                       color=black, tilt_x_deg=-8.0))
    return parts


def _stool() -> list[_Part]:
    wood = (0.62, 0.45, 0.28)
    seat_h, seat_t = 0.46, 0.035
    parts = _legs(0.28, 0.28, seat_h - seat_t, 0.03, 0.03, wood, round_=True)
    parts.append(_Part("seat", "cylinder", (0.17, seat_t), (0, seat_h - seat_t / 2, 0), "y", wood))
    return parts


def _table(top_w: float, top_d: float, height: float, color) -> list[_Part]:
    top_t = 0.03
    parts = _legs(top_w, top_d, height - top_t, 0.045, 0.05, color, round_=False)
    parts.append(_Part("top", "box", (top_w, top_t, top_d), (0, height - top_t / 2, 0), color=color))
    return parts


def _monitor() -> list[_Part]:
    black = (0.06, 0.06, 0.07)
    return [
        _Part("base", "box", (0.24, 0.02, 0.18), (0, 0.01, 0), color=black),
        _Part("neck", "box", (0.05, 0.12, 0.03), (0, 0.08, -0.02), color=black),
        _Part("screen", "box", (0.56, 0.34, 0.035), (0, 0.14 + 0.17, -0.02), color=black),
    ]


def _top_handle(x: float, post: tuple[float, float, float], post_y: float, bar: tuple[float, float, float],
                bar_y: float, color: tuple[float, float, float]) -> list[_Part]:
    """A carry handle on top (suitcase, toolbox): two posts of extents ``post`` centred at (±``x``,
    ``post_y``, 0) and a bar of extents ``bar`` across them centred at (0, ``bar_y``, 0), metres."""
    posts = [_Part(f"handlepost{i}", "box", post, (sx * x, post_y, 0), color=color)
             for i, sx in enumerate((-1, 1))]
    return [*posts, _Part("handle", "box", bar, (0, bar_y, 0), color=color)]


def _suitcase() -> list[_Part]:
    blue, grey = (0.15, 0.22, 0.45), (0.2, 0.2, 0.2)
    w, h, d, wheel_r = 0.42, 0.62, 0.24, 0.03
    parts = [_Part("body", "box", (w, h, d), (0, 2 * wheel_r + h / 2, 0), color=blue)]
    for i, sx in enumerate((-1, 1)):
        parts.append(_Part(f"wheel{i}", "sphere", (wheel_r,), (sx * (w / 2 - 0.04), wheel_r, -d / 2 + 0.04),
                           color=grey))
    top = 2 * wheel_r + h
    return parts + _top_handle(0.06, (0.02, 0.04, 0.025), top + 0.02, (0.14, 0.02, 0.03), top + 0.05, grey)


def _toolbox() -> list[_Part]:
    red, grey = (0.70, 0.10, 0.08), (0.15, 0.15, 0.15)
    w, h, d = 0.45, 0.22, 0.24
    body = _Part("body", "box", (w, h, d), (0, h / 2, 0), color=red)
    return [body, *_top_handle(0.08, (0.02, 0.05, 0.02), h + 0.025, (0.18, 0.025, 0.03), h + 0.0625, grey)]


def _backpack() -> list[_Part]:
    color = (0.12, 0.30, 0.18)
    w, h, d = 0.30, 0.44, 0.17
    parts = [_Part("body", "box", (w, h, d), (0, h / 2, 0), color=color),
             _Part("pocket", "box", (0.22, 0.18, 0.05), (0, 0.12, d / 2 + 0.025), color=color)]
    # Two shoulder straps on the back (−z side) and a carry handle on top.
    for i, sx in enumerate((-1, 1)):
        parts.append(_Part(f"strap{i}", "box", (0.05, 0.36, 0.02), (sx * 0.08, 0.22, -d / 2 - 0.01),
                           color=(0.05, 0.05, 0.05)))
    parts.append(_Part("handle", "box", (0.08, 0.02, 0.02), (0, h + 0.01, 0), color=(0.05, 0.05, 0.05)))
    return parts


def _plasticcontainer() -> list[_Part]:
    clear = (0.80, 0.82, 0.85)
    w, h, d = 0.56, 0.30, 0.39
    return [_Part("body", "box", (w - 0.02, h - 0.02, d - 0.02), (0, (h - 0.02) / 2, 0), color=clear),
            _Part("lid", "box", (w, 0.02, d), (0, h - 0.01, 0), color=(0.25, 0.45, 0.75))]


def _trashbin() -> list[_Part]:
    grey = (0.45, 0.47, 0.50)
    return [_Part("bin", "cylinder", (0.14, 0.36), (0, 0.18, 0), "y", grey),
            _Part("rim", "cylinder", (0.15, 0.02), (0, 0.37, 0), "y", (0.2, 0.2, 0.2))]


def _keyboard() -> list[_Part]:
    parts = [_Part("base", "box", (0.44, 0.02, 0.14), (0, 0.01, 0), color=(0.12, 0.12, 0.13))]
    # Five rows of key blocks standing on the base.
    for row in range(5):
        parts.append(_Part(f"keys{row}", "box", (0.40, 0.012, 0.02), (0, 0.026, -0.05 + 0.025 * row),
                           color=(0.2, 0.2, 0.22)))
    return parts


_BUILDERS: dict[str, Callable[[], list[_Part]]] = {
    **{name: (lambda name=name: _box_parts(name)) for name in BOX_SIZES},
    "backpack": _backpack,
    "basketball": lambda: [_Part("ball", "sphere", (0.12,), (0, 0.12, 0), color=(0.85, 0.40, 0.10))],
    "chairblack": _chairblack,
    "chairwood": _chairwood,
    "keyboard": _keyboard,
    "monitor": _monitor,
    "plasticcontainer": _plasticcontainer,
    "stool": _stool,
    "suitcase": _suitcase,
    "tablesmall": lambda: _table(0.60, 0.45, 0.50, (0.78, 0.70, 0.58)),
    "tablesquare": lambda: _table(0.80, 0.80, 0.73, (0.90, 0.90, 0.88)),
    "toolbox": _toolbox,
    "trashbin": _trashbin,
    "yogaball": lambda: [_Part("ball", "sphere", (0.33,), (0, 0.33, 0), color=(0.55, 0.25, 0.65))],
    "yogamat": lambda: [_Part("mat", "box", (0.61, 0.008, 1.73), (0, 0.004, 0), color=(0.20, 0.55, 0.60))],
}


def _assemble(parts: list[_Part], detail: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Concatenated (vertices, faces, face part ids) of the parts, lowest point moved to y = 0.

    Each part shrinks by ``_PART_GAP`` per side about its centre so that touching parts leave a hairline
    gap: coincident faces would break the ray-parity inside test of the whole mesh.
    """
    meshes = [_part_mesh(p, detail) for p in parts]
    for mesh in meshes:
        center = mesh.bounds.mean(axis=0)
        extent = np.maximum(mesh.extents, 4 * _PART_GAP)
        mesh.vertices = center + (mesh.vertices - center) * (1.0 - 2 * _PART_GAP / extent)
    vertices = np.concatenate([m.vertices for m in meshes]).astype(np.float64)
    offsets = np.cumsum([0] + [len(m.vertices) for m in meshes])[:-1]
    faces = np.concatenate([m.faces + o for m, o in zip(meshes, offsets, strict=True)]).astype(np.int64)
    face_parts = np.concatenate([np.full(len(m.faces), i) for i, m in enumerate(meshes)]).astype(np.int64)
    vertices[:, 1] -= vertices[:, 1].min()
    return vertices, faces, face_parts


def _detail_for(parts: list[_Part], target_faces: int) -> float:
    """The edge length whose tessellation lands near ``target_faces`` (face count ~ 1/edge², refined)."""
    detail = 0.06
    for _ in range(3):
        faces = len(_assemble(parts, detail)[1])
        detail *= float(np.sqrt(faces / target_faces))
    return detail


_CACHE: dict[str, Template] = {}
#: Inset of every part (metres, per side), see :func:`_assemble`.
_PART_GAP = 0.0005


def build_template(name: str) -> Template:
    """The procedural template of category ``name`` (cached; deterministic, no randomness)."""
    if name not in _BUILDERS:
        raise ValueError(f"unknown object category {name!r}; expected one of {', '.join(CATEGORIES)}")
    if name not in _CACHE:
        parts = _BUILDERS[name]()
        target = SIMPLIFIED_FACES.get(name, 1000)
        detail = _detail_for(parts, target)
        v, f, fp = _assemble(parts, detail)
        fv, ff, ffp = _assemble(parts, detail / 3.0)
        _CACHE[name] = Template(
            name=name, vertices=v, faces=f, face_parts=fp, full_vertices=fv, full_faces=ff,
            full_face_parts=ffp, part_names=tuple(p.name for p in parts),
            part_colors=np.array([p.color for p in parts], dtype=np.float64),
        )
    return _CACHE[name]


def simplified_mesh(name: str) -> tuple[np.ndarray, np.ndarray]:
    """(V, 3) vertices (metres) and (F, 3) faces of the simplified procedural template of ``name``."""
    template = build_template(name)
    return template.vertices, template.faces


#: The procedural templates as the built-in source of a template library (photos without ``--templates``).
PROCEDURAL_TEMPLATES = BuiltinTemplates(names=CATEGORIES, build=simplified_mesh)


@functools.lru_cache(maxsize=4)
def photo_templates(folder: str | Path | None) -> TemplateLibrary:
    """The templates of a photo run: ``folder`` (BEHAVE's ``objects/`` layout) if given, else the
    procedural ones; cached per process (one library per folder)."""
    return TemplateLibrary(folder, builtin=PROCEDURAL_TEMPLATES)
