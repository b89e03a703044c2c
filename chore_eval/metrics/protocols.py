"""Named evaluation protocols: which vertices drive the Procrustes, how many surface samples, which unit.

- ``chore-paper``: Procrustes on body + object vertices, 10 000 samples per mesh, tables in cm (CHORE).
- ``rhobin``: the RHOBIN challenge's joint track, Procrustes on body + object, 6 000 samples, mm.
- ``body-only``: Procrustes on the body vertices only, 10 000 samples, cm (human-only tables such as the
  paper's Table 2, and the BEHAVE⁻⁻ comparison).

Human-only predictions are always aligned on the body alone, whatever the protocol says.

A :class:`Protocol` also carries what it does with frames the visibility rule excludes (``rhobin`` keeps
them for the challenge's human track, the others drop them) and the challenge's coverage rule, so that
scoring, tables, plots and the gallery read them from the record rather than from its name.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from chore_eval.common.rng import keyed_rng

#: Metres → display unit factors.
UNIT_SCALES = {"m": 1.0, "cm": 100.0, "mm": 1000.0}
#: The RHOBIN challenge's coverage rule: a track is scored only when at least this fraction of its
#: frames has a prediction (CVPR'23 joint track; its CVPR'24 tracks required 98 % of the images).
RHOBIN_COVERAGE = 0.975


@dataclass(frozen=True)
class Protocol:
    """An evaluation protocol; ``seed`` makes the surface samples of every frame reproducible.

    ``human_track``: a frame the visibility rule excludes is still scored, for the challenge's human
    track only (which has no visibility filter); otherwise it is dropped. ``coverage``: the fraction of
    each track's frames that must have a prediction for the challenge to score it (None: no such rule).
    """

    name: str
    alignment: str  # "body+object" or "body"
    samples: int  # surface samples per mesh for the Chamfer distances
    unit: str  # display unit of distances: "cm" or "mm"
    seed: int = 0
    human_track: bool = False
    coverage: float | None = None

    @property
    def unit_scale(self) -> float:
        """Metres → display unit factor."""
        return UNIT_SCALES[self.unit]

    def frame_rng(self, key: str) -> np.random.Generator:
        """A generator for one frame, fixed by the protocol seed and the frame's key (so the result of a
        frame does not depend on which worker scores it, or in which order)."""
        return keyed_rng(self.seed, key)


PROTOCOLS: dict[str, Protocol] = {
    "chore-paper": Protocol("chore-paper", alignment="body+object", samples=10_000, unit="cm"),
    "rhobin": Protocol("rhobin", alignment="body+object", samples=6_000, unit="mm", human_track=True,
                       coverage=RHOBIN_COVERAGE),
    "body-only": Protocol("body-only", alignment="body", samples=10_000, unit="cm"),
}


def get_protocol(name: str, seed: int = 0) -> Protocol:
    """The preset called ``name`` with sampling seed ``seed``; ValueError naming the choices otherwise."""
    if name not in PROTOCOLS:
        raise ValueError(f"unknown protocol {name!r}; choose one of {', '.join(PROTOCOLS)}")
    return replace(PROTOCOLS[name], seed=seed)
