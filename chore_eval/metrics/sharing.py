"""What scoring several reconstructions of one frame against the same ground truth can share.

:func:`~chore_eval.metrics.score_reconstruction` draws the GT's surface samples from the frame's generator
between the prediction's own draws (prediction body, GT body, prediction object, GT object, GT contact
samples, prediction body again, GT body again). A GT draw depends on the generator's state alone, not on
the prediction: a :class:`~chore_eval.geometry.sampling.MeshSampler` takes 3·count uniforms whatever the
mesh, so two methods whose metrics take the same branches reach each GT draw at the same state.
:class:`SharedGroundTruth` keeps every GT draw under the generator's full state before it; a later draw
at an equal state gets the kept result and the generator is set to the state the first draw left it in,
so every later draw, the prediction's included, is what a fresh draw would have given. A draw at another
state (a method that took another branch) is drawn and kept as new. What does not depend on the
generator is built once: each GT mesh's sampler (face areas and their distribution).

Kept per draw: the samples' KD-tree (:class:`~chore_eval.metrics.surfaces.PointIndex`, for the Chamfers)
and, for contacts, the GT object's samples with their GT contact labels (a KD-tree and ray-cast inside
tests against the GT body). Pure: arrays in, arrays out; one instance per frame, dropped with it.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import TYPE_CHECKING, Any, Literal, TypeVar

import numpy as np

from chore_eval.geometry.sampling import MeshSampler
from chore_eval.metrics.contacts import GroundTruthContacts, ground_truth_contacts
from chore_eval.metrics.surfaces import PointIndex, point_index

if TYPE_CHECKING:
    from chore_eval.metrics.reconstruction import Reconstruction

__all__ = ["SharedGroundTruth"]

Part = Literal["body", "object"]
T = TypeVar("T")


def _frozen(value: Any) -> Any:
    """A hashable copy of a bit generator's state (nested dicts of ints, strings and arrays)."""
    if isinstance(value, dict):
        return tuple((key, _frozen(item)) for key, item in sorted(value.items()))
    if isinstance(value, np.ndarray):
        return value.dtype.str, value.shape, value.tobytes()
    return value


class SharedGroundTruth:
    """The generator-keyed GT draws of one frame (see the module docstring) for the GT meshes of ``gt``
    (body; object when it has one). ``hits`` / ``draws`` count the draws served from the kept ones and
    those drawn."""

    def __init__(self, gt: Reconstruction) -> None:
        self.gt = gt
        self.hits = 0
        self.draws = 0
        self._samplers: dict[Part, MeshSampler] = {}
        self._kept: dict[tuple[Any, ...], tuple[Any, dict[str, Any]]] = {}

    def sampler(self, part: Part) -> MeshSampler:
        """The GT body's or object's sampler, built on first use (ValueError for a mesh without area)."""
        if part not in self._samplers:
            vertices, faces = ((self.gt.body_vertices, self.gt.body_faces) if part == "body"
                               else (self.gt.object_vertices, self.gt.object_faces))
            self._samplers[part] = MeshSampler(vertices, faces)
        return self._samplers[part]

    def surface(self, part: Part, count: int, rng: np.random.Generator) -> PointIndex:
        """The KD-tree of ``count`` samples on the GT ``part``, drawn from ``rng`` (or kept from an equal
        state; ``rng`` ends where the draw leaves it)."""
        return self._draw(("surface", part, count), rng,
                          lambda r: point_index(self.sampler(part).sample(count, r).points, "y"))

    def contacts(self, count: int, threshold: float, rng: np.random.Generator) -> GroundTruthContacts:
        """:func:`~chore_eval.metrics.contacts.ground_truth_contacts` of ``count`` samples on the GT object
        against the GT body at ``threshold`` metres, drawn from ``rng`` (or kept, as :meth:`surface`)."""
        body = (self.gt.body_vertices, self.gt.body_faces)
        return self._draw(("contacts", count, threshold), rng,
                          lambda r: ground_truth_contacts(body, self.sampler("object"), count, r, threshold))

    def _draw(self, what: tuple[Any, ...], rng: np.random.Generator,
              draw: Callable[[np.random.Generator], T]) -> T:
        generator = rng.bit_generator
        key = (what, type(generator).__name__, _frozen(generator.state))
        if key in self._kept:
            value, after = self._kept[key]
            generator.state = after
            self.hits += 1
            return value
        value = draw(rng)
        self._kept[key] = (value, generator.state)
        self.draws += 1
        return value
