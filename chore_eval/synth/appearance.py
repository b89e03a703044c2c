"""Random but plausible appearance: skin tones, hair, clothing colours and stripes, object tints, light.

Per-vertex body colours come from the body's part labels (CHORE's 14 parts) and its rest-pose
coordinates, so stripes and the hair line stay attached to the body as it moves. Real people look
different from the front and the back (faces, shirt fronts, shoe toes); without such cues a network
cannot tell a body's left from its right in a back view, so the hair covers the back of the head, the
shirt has a front panel (zip, buttons or print) and the shoes have toe caps.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

#: Skin tones from light to dark (linear RGB in [0, 1]).
SKIN_TONES = np.array([
    [0.96, 0.80, 0.69], [0.92, 0.72, 0.60], [0.84, 0.62, 0.48], [0.72, 0.52, 0.38],
    [0.58, 0.40, 0.28], [0.45, 0.30, 0.20], [0.33, 0.22, 0.15],
])
HAIR = np.array([[0.05, 0.04, 0.03], [0.20, 0.12, 0.06], [0.45, 0.30, 0.15], [0.75, 0.62, 0.40],
                 [0.50, 0.50, 0.50]])
_SKIN_PARTS = (0, 2, 7)  # head, both hands
_SHIRT_PARTS = (11, 5, 10)  # torso, upper arms
_SLEEVE_PARTS = (4, 9)  # forearms: sleeve or skin
_PANTS_PARTS = (12, 13, 3, 8)
_SHOE_PARTS = (1, 6)
_TORSO = 11


@dataclass(frozen=True)
class Appearance:
    """A subject's look. Colours RGB in [0, 1]; ``stripe_period`` metres (0 = plain shirt)."""

    skin: np.ndarray
    hair: np.ndarray
    shirt: np.ndarray
    shirt_alt: np.ndarray
    stripe_period: float
    long_sleeves: bool
    pants: np.ndarray
    shoes: np.ndarray
    shirt_front: np.ndarray  # the front panel of the shirt
    toe_caps: np.ndarray


def _colour(rng: np.random.Generator, lo: float = 0.05, hi: float = 0.95) -> np.ndarray:
    return rng.uniform(lo, hi, size=3)


def random_appearance(rng: np.random.Generator) -> Appearance:
    """A random subject appearance."""
    return Appearance(
        skin=SKIN_TONES[rng.integers(len(SKIN_TONES))] * rng.uniform(0.95, 1.05),
        hair=HAIR[rng.integers(len(HAIR))],
        shirt=_colour(rng), shirt_alt=_colour(rng),
        stripe_period=float(rng.choice([0.0, 0.0, 0.06, 0.1])),
        long_sleeves=bool(rng.random() < 0.5),
        pants=_colour(rng, 0.05, 0.6), shoes=_colour(rng, 0.02, 0.4),
        shirt_front=_colour(rng), toe_caps=_colour(rng, 0.6, 0.95),
    )


def body_vertex_colors(look: Appearance, part_labels: np.ndarray, rest_vertices: np.ndarray,
                       head_top: float) -> np.ndarray:
    """(V, 3) vertex colours of a body from its part labels (V,) and rest vertices (V, 3), y up.

    Hair covers head vertices above ``head_top`` − 0.08 m and behind the face (the body faces +z); the
    shirt front panel is the torso's front half within 8 cm of the midline (x = 0); toe caps are the
    front halves of the feet.
    """
    colors = np.tile(look.shirt, (len(part_labels), 1))
    labels = np.asarray(part_labels)
    if look.stripe_period > 0:
        stripe = (np.floor(rest_vertices[:, 1] / look.stripe_period) % 2 == 1) & np.isin(labels, _SHIRT_PARTS)
        colors[stripe] = look.shirt_alt
    colors[np.isin(labels, _SKIN_PARTS)] = look.skin
    if not look.long_sleeves:
        colors[np.isin(labels, _SLEEVE_PARTS)] = look.skin
    colors[np.isin(labels, _PANTS_PARTS)] = look.pants
    torso = labels == _TORSO
    if torso.any():
        front = rest_vertices[:, 2] > np.median(rest_vertices[torso, 2])
        colors[torso & front & (np.abs(rest_vertices[:, 0]) < 0.08)] = look.shirt_front
    colors[np.isin(labels, _SHOE_PARTS)] = look.shoes
    for part in _SHOE_PARTS:
        foot = labels == part
        if foot.any():
            colors[foot & (rest_vertices[:, 2] > np.median(rest_vertices[foot, 2]))] = look.toe_caps
    head = labels == 0
    if head.any():
        face_z = rest_vertices[head, 2].max()
        hair = head & ((rest_vertices[:, 1] > head_top - 0.08) | (rest_vertices[:, 2] < face_z - 0.1))
        colors[hair] = look.hair
    return colors


def face_colors(vertex_colors: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """(F, 3) per-face colour: the colour of each face's first vertex."""
    return vertex_colors[faces[:, 0]]


def object_face_colors(part_colors: np.ndarray, face_parts: np.ndarray, rng: np.random.Generator
                       ) -> np.ndarray:
    """(F, 3) object face colours: the template's part colours mixed 40 % with a random tint."""
    tint = rng.uniform(0.1, 0.9, size=3)
    mixed = 0.6 * part_colors + 0.4 * tint
    return mixed[face_parts]


def random_light(rng: np.random.Generator) -> np.ndarray:
    """(3,) unit direction towards a light above the scene (elevation 35–80°), scene frame."""
    az = rng.uniform(0, 2 * np.pi)
    el = np.radians(rng.uniform(35, 80))
    return np.array([np.cos(el) * np.sin(az), np.sin(el), np.cos(el) * np.cos(az)])
