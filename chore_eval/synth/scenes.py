"""Place an object against a posed body the way BEHAVE's subjects interact with it.

Every (category, action) maps to an interaction *mode* (carry, lift, sit, hang, back, table, stand_on,
lie_on). A mode sets the object's orientation relative to the body's facing, an initial position from
body landmarks (hands, pelvis, chest) and a separation direction. The object (or, for sitting, standing
and lying, the body) then slides along that direction to the position where the two just touch: at most
``PENETRATION_TOL`` of the body inside the object, measured numerically with the object's exact signed
distance (:class:`~chore_eval.geometry.distances.MeshQuery`). All geometry in the scene frame (metres,
y up, floor on y = 0).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import open3d as o3d
from scipy.spatial.transform import Rotation

from chore_eval.body.skeleton import part_ids
from chore_eval.geometry.distances import MeshQuery
from chore_eval.synth.procedural import Template

#: Deepest allowed body vertex inside the object, metres.
PENETRATION_TOL = 0.006
#: Distance under which a body vertex counts as touching the object (BEHAVE's contact rule), metres.
CONTACT_DIST = 0.02

#: Typical BEHAVE actions per category, each with its interaction mode.
CATEGORY_ACTIONS: dict[str, tuple[tuple[str, str], ...]] = {
    "backpack": (("back", "back"), ("hand", "hang")),
    "basketball": (("hold", "carry"),),
    **{box: (("lift", "lift"), ("carry", "carry")) for box in
       ("boxlarge", "boxlong", "boxmedium", "boxsmall", "boxtiny")},
    "chairblack": (("sit", "sit"), ("lift", "hang")),
    "chairwood": (("sit", "sit"), ("lift", "hang")),
    "keyboard": (("move", "carry"),),
    "monitor": (("move", "carry"),),
    "plasticcontainer": (("lift", "lift"),),
    "stool": (("sit", "sit"), ("lift", "carry")),
    "suitcase": (("lift", "hang"),),
    "tablesmall": (("move", "table"),),
    "tablesquare": (("move", "table"),),
    "toolbox": (("lift", "hang"),),
    "trashbin": (("lift", "carry"),),
    "yogaball": (("sit", "sit"), ("play", "carry")),
    "yogamat": (("stand", "stand_on"), ("lie", "lie_on")),
}

_HANDS_AND_FOREARMS = ("left_forearm", "left_midarm", "right_forearm", "right_midarm")
_SEAT = ("torso", "upper_left_leg", "upper_right_leg")
#: CHORE part ids (``chore_eval.body.PART_NAMES``) that should touch the object in each mode (at least
#: one of them). CHORE's "forearm" is the hand and wrist, its "midarm" the forearm.
CONTACT_PARTS: dict[str, frozenset[int]] = {
    "carry": frozenset(part_ids(*_HANDS_AND_FOREARMS)),
    "lift": frozenset(part_ids(*_HANDS_AND_FOREARMS)),
    "table": frozenset(part_ids(*_HANDS_AND_FOREARMS)),
    "hang": frozenset(part_ids("right_forearm", "right_midarm")),
    "back": frozenset(part_ids("torso", "left_upperarm", "right_upperarm")),
    "sit": frozenset(part_ids(*_SEAT)),
    "stand_on": frozenset(part_ids("left_foot", "right_foot")),
    "lie_on": frozenset(part_ids("head", "left_leg", "left_upperarm", "right_leg", "right_upperarm", *_SEAT)),
}
_BODY_MOVES = {"sit", "stand_on", "lie_on"}
_HAND_PARTS = part_ids("left_forearm", "right_forearm")
_SEAT_PARTS = part_ids(*_SEAT)
(_RIGHT_HAND,) = part_ids("right_forearm")
(_TORSO,) = part_ids("torso")
#: Horizontal offset (along the body's facing) of the seat centre from the pelvis, metres.
_SEAT_OFFSET = {"chairblack": 0.03, "chairwood": 0.04, "stool": 0.06, "yogaball": -0.06}
#: Seat heights (metres) used to angle the thighs so the feet reach the floor.
SEAT_HEIGHT = {"chairblack": 0.50, "chairwood": 0.45, "stool": 0.46, "yogaball": 0.66}


@dataclass
class Placement:
    """Result of :func:`place_object` (scene frame).

    ``rotation`` (3, 3) and ``center`` (3,) pose the template as R·(v − c) + center (BEHAVE's
    convention, c = vertex mean); ``body_offset`` (3,) is added to the body's vertices and joints;
    ``penetration`` is the deepest body vertex inside the object and ``gap`` the smallest body-object
    distance (metres), both after placement.
    """

    rotation: np.ndarray
    center: np.ndarray
    body_offset: np.ndarray
    penetration: float
    gap: float


def modes_for(category: str) -> tuple[tuple[str, str], ...]:
    """(action, mode) pairs of a category."""
    if category not in CATEGORY_ACTIONS:
        raise ValueError(f"unknown object category {category!r}")
    return CATEGORY_ACTIONS[category]


def mode_of(category: str, action: str) -> str:
    """The interaction mode of ``category``'s ``action``."""
    for name, mode in modes_for(category):
        if name == action:
            return mode
    raise ValueError(f"{category} has no action {action!r}; expected one of "
                     f"{', '.join(a for a, _ in modes_for(category))}")


def object_rotation(mode: str, category: str, body_yaw_deg: float, rng_yaw_deg: float = 0.0) -> np.ndarray:
    """(3, 3) object rotation for a body facing ``body_yaw_deg`` (template front +z turned with it)."""
    extra = {"hang": 90.0, "back": 180.0}.get(mode, 0.0)
    return Rotation.from_euler("y", body_yaw_deg + extra + rng_yaw_deg, degrees=True).as_matrix()


def _inside_depth(query: MeshQuery, points: np.ndarray) -> np.ndarray:
    """(N,) depth of each point inside the closed mesh (0 outside): a cheap ray-parity occupancy test
    (majority of three rays) first, exact distances only for the points found inside."""
    depth = np.zeros(len(points))
    if not len(points):
        return depth
    tensor = o3d.core.Tensor(np.ascontiguousarray(points, dtype=np.float32))
    inside = query.scene.compute_occupancy(tensor, nsamples=3).numpy() > 0.5
    if inside.any():
        depth[inside] = query.unsigned_distance(points[inside])
    return depth


def penetration_depth(query: MeshQuery, points: np.ndarray) -> float:
    """Deepest of ``points`` (N, 3) inside the closed mesh of ``query`` (0 when none is inside), metres.

    Only points inside the mesh's bounding box are tested.
    """
    lo, hi = query.vertices.min(axis=0), query.vertices.max(axis=0)
    candidates = points[np.all((points > lo) & (points < hi), axis=1)]
    return float(_inside_depth(query, candidates).max()) if len(candidates) else 0.0


def _slide(query: MeshQuery, body: np.ndarray, direction: np.ndarray, tol: float, approach: bool = True
           ) -> float:
    """Signed distance s along ``direction`` to move the object (relative to ``body`` points) so that
    they touch (1D; used where the body comes down onto a seat or a mat).

    While the body is more than ``tol`` inside, move away (s > 0; doubling then bisection); otherwise
    approach (s < 0, only when ``approach``) by sphere tracing on the exact unsigned distance until the gap
    is under 2 mm. When nothing is met within 1.5 m the object stays where it is (s = 0).
    """

    def pen(s: float) -> float:
        return penetration_depth(query, body - s * direction)

    if not len(body):
        return 0.0
    if pen(0.0) > tol:
        lo, hi = 0.0, 0.04
        while pen(hi) > tol:
            lo, hi = hi, hi * 2.0
            if hi > 3.0:
                return hi
        for _ in range(12):
            mid = 0.5 * (lo + hi)
            if pen(mid) > tol:
                lo = mid
            else:
                hi = mid
        return hi
    if not approach:
        return 0.0
    s = 0.0
    for _ in range(80):
        gap = float(query.unsigned_distance(body - s * direction).min())
        if gap < 0.002:
            return s
        s -= gap
        if s < -1.5:
            break
    return 0.0


def place_object(mode: str, template: Template, body_vertices: np.ndarray, part_labels: np.ndarray,
                 body_yaw_deg: float, rng: np.random.Generator) -> Placement:
    """Place ``template`` for interaction ``mode`` against a body (vertices (V, 3), scene frame).

    Standing modes first put the body's lowest point on the floor. Returns a :class:`Placement`.
    """
    yaw = np.radians(body_yaw_deg)
    forward = np.array([np.sin(yaw), 0.0, np.cos(yaw)])
    left = np.array([np.cos(yaw), 0.0, -np.sin(yaw)])
    up = np.array([0.0, 1.0, 0.0])
    R = object_rotation(mode, template.name, body_yaw_deg, rng.normal(0.0, 4.0))
    local = (template.vertices - template.vertices.mean(axis=0)) @ R.T  # posed about the origin
    lo, hi = local.min(axis=0), local.max(axis=0)

    body = np.asarray(body_vertices, dtype=np.float64)
    offset = np.zeros(3)
    if mode not in _BODY_MOVES:
        offset[1] = -body[:, 1].min()
    body = body + offset
    hands = body[np.isin(part_labels, _HAND_PARTS)]
    right_hand = body[part_labels == _RIGHT_HAND]
    pelvis_xz = body[np.isin(part_labels, _SEAT_PARTS)].mean(axis=0)
    center = np.zeros(3)

    if mode in ("carry", "lift"):
        # Just beyond the hands, its lower near edge in them; the search then settles it onto the hands.
        h = hands.mean(axis=0)
        center = h + forward * (0.02 - float((local @ forward).min()))
        center[1] = h[1] - 0.05 - lo[1]
        search = (np.isin(part_labels, _HAND_PARTS), up, forward)
    elif mode == "hang":
        # Hanging from the right hand, beside the body.
        h = right_hand.mean(axis=0)
        half_lateral = np.abs(local @ left).max()
        center = h - left * (half_lateral - 0.02)
        center[1] = h[1] + 0.03 - hi[1]
        search = (part_labels == _RIGHT_HAND, up, -left)
    elif mode == "back":
        torso = body[part_labels == _TORSO]
        chest = torso.mean(axis=0)
        depth = float(np.abs(local @ forward).max())
        center = chest - forward * (depth + 0.02)
        center[1] = torso[:, 1].max() - 0.12 - hi[1]
        search = (part_labels == _TORSO, up, -forward)
    elif mode == "table":
        h = hands.mean(axis=0)
        near = float((local @ forward).min())
        center = h + forward * (0.08 - near)
        center[1] = h[1] + 0.01 - hi[1]
        search = (np.isin(part_labels, _HAND_PARTS), up, forward)
    elif mode == "sit":
        center = pelvis_xz + forward * _SEAT_OFFSET.get(template.name, 0.03)
        center[1] = -lo[1]  # on the floor
        seat = body[np.isin(part_labels, _SEAT_PARTS)]
        offset[1] += (center[1] + hi[1]) + 0.02 - seat[:, 1].min()
        search = None
    elif mode in ("stand_on", "lie_on"):
        center = pelvis_xz.copy()
        center[1] = -lo[1]
        offset[1] += (center[1] + hi[1]) + 0.02 - body[:, 1].min()
        search = None
    else:
        raise ValueError(f"unknown interaction mode {mode!r}")
    body = np.asarray(body_vertices, dtype=np.float64) + offset

    query = MeshQuery(local + center, template.faces)
    if search is None:
        # The body comes down onto the object (seat, mat) until they touch.
        offset = offset + _slide(query, body, -up, PENETRATION_TOL) * up
    else:
        target, axis_a, axis_b = search
        center = center + _search(query, body, body[target], axis_a, axis_b, PENETRATION_TOL)
    final_body = np.asarray(body_vertices, dtype=np.float64) + offset
    final = MeshQuery(local + center, template.faces)
    return Placement(rotation=R, center=center, body_offset=offset,
                     penetration=penetration_depth(final, final_body),
                     gap=float(final.unsigned_distance(final_body).min()))


def _search(query: MeshQuery, body: np.ndarray, target: np.ndarray, axis_a: np.ndarray, axis_b: np.ndarray,
            tol: float, extent: float = 0.6) -> np.ndarray:
    """The object displacement (3,) in the plane of ``axis_a``/``axis_b`` (within ``extent`` metres; along
    ``axis_b``, the direction away from the body, at most 5 cm backwards) that
    brings the object closest to the ``target`` body points (the parts meant to touch it) while no body
    point is more than ``tol`` inside it and the object stays above the floor. A coarse grid, then two
    finer grids around the best cell; ties go to the smaller displacement.
    """
    axes = np.stack([axis_a / np.linalg.norm(axis_a), axis_b / np.linalg.norm(axis_b)])
    lo = query.vertices.min(axis=0) - extent - 0.01
    hi = query.vertices.max(axis=0) + extent + 0.01
    # Every second body vertex (every fourth target vertex) is dense enough for the search (~1–2 cm apart);
    # the result is re-measured on all of them.
    near = body[::2][np.all((body[::2] > lo) & (body[::2] < hi), axis=1)]
    target = target[::4]
    bottom = float(query.vertices[:, 1].min())
    box_lo, box_hi = query.vertices.min(axis=0), query.vertices.max(axis=0)

    def scores(coords: np.ndarray) -> np.ndarray:
        deltas = coords @ axes
        n = len(deltas)
        gap = query.unsigned_distance((target[None] - deltas[:, None]).reshape(-1, 3)).reshape(n, -1).min(1)
        pen = np.zeros(n)
        if len(near):
            moved = near[None] - deltas[:, None]  # (n, M, 3) body points relative to the object
            in_box = np.all((moved > box_lo) & (moved < box_hi), axis=2)
            depth = np.zeros(in_box.shape)
            depth[in_box] = _inside_depth(query, moved[in_box])
            pen = depth.max(axis=1)
        ok = (pen <= tol) & (bottom + deltas[:, 1] >= -1e-3)
        return np.where(ok, gap + 0.15 * np.linalg.norm(coords, axis=1), np.inf)

    # The second axis points away from the body: never search more than 5 cm the other way, or the
    # object could jump through the body to its other side.
    best, step = np.zeros(2), extent / 4.0
    for level in range(4):
        grid_a = np.arange(-4, 5) if level == 0 else np.arange(-2, 3)
        grid_b = np.arange(-1, 5) if level == 0 else np.arange(-2, 3)
        coords = best + step * np.stack(np.meshgrid(grid_a, grid_b, indexing="ij"), axis=-1).reshape(-1, 2)
        coords = coords[coords[:, 1] >= -0.05]
        values = scores(coords)
        if np.isfinite(values).any():
            best = coords[int(np.argmin(values))]
        step /= 2.5
    return best @ axes


def contact_parts(body_vertices: np.ndarray, part_labels: np.ndarray, object_vertices: np.ndarray,
                  object_faces: np.ndarray, threshold: float = CONTACT_DIST) -> set[int]:
    """CHORE part ids of the body vertices within ``threshold`` metres of the object surface."""
    d = MeshQuery(object_vertices, object_faces).unsigned_distance(body_vertices)
    return {int(p) for p in np.unique(part_labels[d < threshold])}
