"""What each ablation row and baseline runs: method, checkpoint variant, the fitter options it changes.

Rows follow the paper's ablation table (``docs/fitter.md#the-ablation-rows``; folder names and paper
numbers in :data:`chore_eval.evaluation.paper.ABLATION_ROWS`). Each fitted row is one
``chore-eval run --method chore`` with the listed options added to the common ones (profile, checkpoint,
split, view, seed); row a fits nothing and scores the neural points that row g saved. The definitions
are written into ``ablation.md``.
"""

from __future__ import annotations

from dataclasses import dataclass

from chore_eval.evaluation.paper import ABLATION_BY_KEY

#: Options of every fitted row, before the row's own: the overlap rescue off
#: (``docs/fitter.md#the-overlap-rescue``). The rows measure the paper's components, which the release
#: runs without a rescue; a rescue would repair exactly the misses a removed component causes (on the
#: demo's two sequences it refits views of rows b, c and e) and so hide its effect.
CHORE_ROW_ARGS: tuple[str, ...] = ("--chore-rescue", "0")


@dataclass(frozen=True)
class RowSpec:
    """One ablation row: its paper letter, the checkpoint variant it needs (None for row a, which uses
    row g's outputs), the method it runs, the options it adds, and its definition in words."""

    key: str
    checkpoint: str | None
    args: tuple[str, ...] = ()
    definition: str = ""
    method: str = "chore"
    checkpoint_option: str | None = "--chore-checkpoint"

    @property
    def folder(self) -> str:
        return ABLATION_BY_KEY[self.key].folder


ROWS: tuple[RowSpec, ...] = (
    RowSpec("a", None, definition=(
        "no fitting: the neural point clouds that row g's fit saved (`k<view>.neural.npz`, "
        "`--chore-save-neural`), moved onto the ground truth by the Procrustes transform of g's fitted "
        "meshes (body + object vertices), Chamfer against the protocol's GT surface samples; the points "
        "are used as saved (docs/fitter.md#the-ablation-rows, row a)"), method="", checkpoint_option=None),
    RowSpec("b", "weak-perspective", definition=(
        "the weak-perspective checkpoint (items translated so the body centre sits at z0, orthographic "
        "projection with scale), fitted in that variant's frame with its training crop rule (no zoom), "
        "body-depth target z0; fitter options as g")),
    RowSpec("c", "direct-perspective", definition=(
        "the direct-perspective checkpoint (unscaled items), fitted in the real camera frame with its "
        "training crop rule (no zoom), body-depth target from the centre field; fitter options as g")),
    RowSpec("d", "depth-aware", ("--chore-rotation-init", "identity"), definition=(
        "object rotation initialised to the identity instead of the rotation field (the release's "
        "commented-out `torch.eye(3)`); everything else as g")),
    RowSpec("e", "depth-aware", ("--chore-translation-init", "body", "--chore-no-ocent"), definition=(
        "no predicted object translation: the object starts at the fitted body centre (offset 0) and "
        "the object-centre term is off, the literal reading of \"w/o f^c\" for the object; the human "
        "initialisation still uses the centre field's x, y (docs/fitter.md#the-ablation-rows, row e)")),
    RowSpec("f", "depth-aware", ("--chore-no-contact",), definition=(
        "the contact term removed from the last object phase, which is otherwise unchanged")),
    RowSpec("g", "depth-aware", ("--chore-save-neural",), definition=(
        "the full fit with the depth-aware checkpoint (the release's method); it also saves the neural "
        "points row a scores")),
)
ROWS_BY_KEY = {row.key: row for row in ROWS}


@dataclass(frozen=True)
class BaselineSpec:
    """A baseline method run on the same views: the tables it appears in and its own options."""

    name: str
    tables: tuple[str, ...]  # "table1" (combined alignment), "table2" (body-only alignment)
    args: tuple[str, ...] = ()


BASELINES: tuple[BaselineSpec, ...] = (
    BaselineSpec("phosa", ("table1", "table2"), ("--phosa-rescue", "0")),  # as the rows: no rescue
    BaselineSpec("naive", ("table1",)),
    BaselineSpec("mocap", ("table2",)),
)


def parse_rows(text: str) -> tuple[str, ...]:
    """``"abcdefg"`` (any order, any subset) → the row letters in table order; g is always included
    because every difference is taken to it. ValueError for another letter."""
    letters = {c for c in text.lower() if not c.isspace() and c != ","}
    unknown = sorted(letters - set(ROWS_BY_KEY))
    if unknown or not letters:
        raise ValueError(f"--rows {text!r}: expected letters among {''.join(ROWS_BY_KEY)}")
    letters.add("g")
    return tuple(row.key for row in ROWS if row.key in letters)
