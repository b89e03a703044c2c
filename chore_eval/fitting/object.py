"""The object stage (FITTER.md §1.8, §3.4.6): the template fitted to the predicted object UDF, the
object-centre field, the occlusion-aware silhouette and the contacts with the fixed body.

- O1: Adam(t, R, s) lr 0.006: ``900·mean min(f_o, 0.8)``, ``100·(s − 1)²``, ``225·ocent``;
- O2 (skipped without an object mask or with ``ablation.silhouette`` off): a new Adam(R, s, t) lr
  0.006: the silhouette (``FitWeights.mask_at(res)``), ``100·(s − 1)²``, ``100·mean((t − t_O2)²)``;
- O3: a new Adam(t, s) lr 0.002, R and the body frozen: the O1 terms plus ``900·contact`` (part-grouped,
  with the release's fallbacks; off for ablation row f) and ``9·collide``.

The object is posed as s·(R·v + t) on the centred template (CHORE's convention, scale about the camera
centre). The body is never moved here. Owned by the ``fitter-object`` engineer; the interface below is
what :func:`chore_eval.fitting.chore.fit_view` calls.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from chore_eval.fitting.camera import FitCamera
from chore_eval.fitting.config import FitConfig
from chore_eval.fitting.fields import FieldQuery
from chore_eval.fitting.human import HumanFit
from chore_eval.fitting.init import FitTemplate, ObjectInit
from chore_eval.fitting.optim import PhaseResult


@dataclass
class ObjectFit:
    """The fitted object (fit frame, metres), posed as s·(R·v + t) on ``FitTemplate.vertices``.

    ``R`` (3, 3) in SO(3) (column convention), ``t`` (3,), ``s``; ``vertices`` (V, 3) the posed template;
    ``R_init`` the rotation actually started from (one of ``ObjectInit.candidates``); ``phases`` O1–O3
    (a skipped phase has 0 steps); ``contacts`` counts for ``chore.json`` (body contact vertices, object
    contact points, part pairs, which fallback was used).
    """

    R: np.ndarray
    t: np.ndarray
    s: float
    vertices: np.ndarray
    R_init: np.ndarray | None = None
    phases: dict[str, PhaseResult] = field(default_factory=dict)
    contacts: dict[str, Any] = field(default_factory=dict)


def fit_object(fields: FieldQuery, camera: FitCamera, human: HumanFit, body_faces: np.ndarray,
               body_parts: np.ndarray, template: FitTemplate, init: ObjectInit, obj_mask: np.ndarray,
               person_mask: np.ndarray, config: FitConfig, rng: np.random.Generator) -> ObjectFit:
    """Fit the object of one view with the body ``human`` fixed (see the module docstring).

    ``body_faces`` (F, 3) and ``body_parts`` (V,) 0..13 belong to ``human.vertices``; ``init`` is the
    start (its ``candidates``: keep the lowest ``object + mask`` loss at init); ``obj_mask`` (visible
    object) and ``person_mask`` are (H, W) in the pixels ``camera.K`` describes; ``rng`` is the view's
    seeded generator (SVD noise when ``quirks.svd_noise`` > 0).
    """
    raise NotImplementedError("the object stage is being written on the fitter-object branch")
