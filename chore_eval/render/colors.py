"""One colour per method, shared by every plot and picture of a report.

Methods the toolkit registers keep the same colour in every report (matplotlib's tab10 hues), also under
the labels reports give them ("CHORE (row g)", "PHOSA-style", "FrankMocap (simulated)"); any other name
(an ablation folder, a user's method) takes the next unused tab10 colour in the order the report lists
its runs. A prediction is drawn with its method's colour on the object and a light tint of it on
the human; the ground truth is drawn in greys.
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass

RGB = tuple[float, float, float]

#: matplotlib's tab10 palette (RGB in [0, 1]).
TAB10: tuple[RGB, ...] = (
    (0.122, 0.467, 0.706), (1.000, 0.498, 0.055), (0.173, 0.627, 0.173), (0.839, 0.153, 0.157),
    (0.580, 0.404, 0.741), (0.549, 0.337, 0.294), (0.890, 0.467, 0.761), (0.498, 0.498, 0.498),
    (0.737, 0.741, 0.133), (0.090, 0.745, 0.812),
)

#: Fixed colours of the registered methods (indices into :data:`TAB10`).
KNOWN_METHODS = {"chore": 0, "phosa": 1, "mocap": 2, "naive": 5}
#: Other first words that name a registered method in a report's labels ("PHOSA-style", "FrankMocap").
ALIASES = {"phosa-style": "phosa", "frankmocap": "mocap"}


def known_method(name: str) -> str | None:
    """The registered method a run label names by its first word, case-insensitively ("CHORE (row g)"
    → chore, "FrankMocap (simulated)" → mocap), or None."""
    words = name.strip().lower().replace("(", " ").split()
    first = words[0] if words else ""
    first = ALIASES.get(first, first)
    return first if first in KNOWN_METHODS else None

#: How far the human's tint goes from the method colour towards white.
HUMAN_TINT = 0.55


def method_colors(names: Iterable[str]) -> dict[str, RGB]:
    """{name: RGB} for the methods of one report: registered methods keep their fixed colour, the others
    take the unused tab10 colours in order (cycling when there are more than ten)."""
    names = list(dict.fromkeys(names))
    known = {n: known_method(n) for n in names}
    taken = {KNOWN_METHODS[m] for m in known.values() if m is not None}
    free = [i for i in range(len(TAB10)) if i not in taken] or list(range(len(TAB10)))
    out: dict[str, RGB] = {}
    k = 0
    for name in names:
        if known[name] is not None:
            out[name] = TAB10[KNOWN_METHODS[known[name]]]
        else:
            out[name] = TAB10[free[k % len(free)]]
            k += 1
    return out


def method_color(name: str) -> RGB:
    """The colour of one method shown alone (registered methods: their fixed colour; else tab10 blue)."""
    return method_colors([name])[name]


@dataclass(frozen=True)
class Palette:
    """Colours (RGB in [0, 1]) of one reconstruction's picture: human, object, contact marks."""

    human: RGB
    object: RGB
    contact: RGB = (1.0, 0.86, 0.0)


def tint(color: RGB, amount: float = HUMAN_TINT) -> RGB:
    """``color`` moved ``amount`` of the way towards white."""
    return tuple(c + (1.0 - c) * amount for c in color)  # type: ignore[return-value]


def method_palette(color: RGB) -> Palette:
    """A prediction's palette: the object in the method colour, the human in a light tint of it."""
    return Palette(human=tint(color), object=tuple(color))  # type: ignore[arg-type]


#: The ground truth: light grey human, dark grey object.
GT_PALETTE = Palette(human=(0.78, 0.78, 0.78), object=(0.38, 0.38, 0.40), contact=(1.0, 0.86, 0.0))
