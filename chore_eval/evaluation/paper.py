"""The CHORE paper's published numbers (Xie et al., ECCV 2022) and the orderings they claim.

All values are Chamfer distances (v2v for Table 2's first line) in **cm** on the BEHAVE test set
(Kinect 1, object visibility ≥ 0.3): Table 1 and the ablation after Procrustes on the combined body +
object mesh; Table 2 after Procrustes on the SMPL mesh alone. No std is published for the ablation.

An *ordering* is a claim "lhs < rhs" on one metric that the paper's numbers make; reports test each one
on our data with a paired bootstrap interval of rhs − lhs.
"""

from __future__ import annotations

from dataclasses import dataclass

PAPER_UNIT = "cm"
PAPER_SOURCE = "CHORE (Xie et al., ECCV 2022), BEHAVE test set, Kinect 1"


@dataclass(frozen=True)
class AblationRow:
    """One line of the paper's ablation table: its letter, our folder name, a label, SMPL / object cm."""

    key: str
    folder: str
    label: str
    smpl: float
    object: float


#: The ablation table in the paper's order; ``folder`` is the score/prediction folder name in a run.
ABLATION_ROWS: tuple[AblationRow, ...] = (
    AblationRow("a", "a_neural_recon", "a. neural reconstruction only", 14.06, 15.34),
    AblationRow("b", "b_weak_perspective", "b. weak perspective", 9.14, 25.24),
    AblationRow("c", "c_direct_perspective", "c. direct perspective", 7.63, 15.58),
    AblationRow("d", "d_no_rotation_init", "d. w/o rotation init (f^R)", 6.58, 17.54),
    AblationRow("e", "e_no_translation_init", "e. w/o translation init (f^c)", 6.26, 14.25),
    AblationRow("f", "f_no_contact", "f. w/o contact", 5.51, 10.86),
    AblationRow("g", "g_full", "g. full", 5.58, 10.66),
)
ABLATION_BY_KEY = {row.key: row for row in ABLATION_ROWS}
REFERENCE_ROW = "g"

#: Table 1 (BEHAVE): method → (SMPL mean, SMPL std, object mean, object std), cm.
TABLE1 = {"phosa": (12.17, 11.13, 26.62, 21.87), "chore": (5.58, 2.11, 10.66, 7.71)}

#: Table 2 (human only, Procrustes on SMPL): method → (v2v, Chamfer), cm. FrankMocap is our ``mocap``.
TABLE2 = {"phosa": (6.90, 6.11), "mocap": (6.91, 6.12), "chore": (5.46, 5.27)}


@dataclass(frozen=True)
class Ordering:
    """The paper's claim that ``lhs`` has a lower ``metric`` than ``rhs`` (names of rows or methods)."""

    lhs: str
    rhs: str
    metric: str  # a frames.csv column
    paper_lhs: float
    paper_rhs: float

    @property
    def text(self) -> str:
        return f"{self.lhs} < {self.rhs}"


def ablation_orderings() -> list[Ordering]:
    """Every row against g on both metrics, in the direction the paper's numbers give, then c < b."""
    g = ABLATION_BY_KEY[REFERENCE_ROW]
    out = []
    for row in ABLATION_ROWS:
        if row.key == REFERENCE_ROW:
            continue
        for metric, mine, ref in (("chamfer_human", row.smpl, g.smpl),
                                  ("chamfer_object", row.object, g.object)):
            out.append(Ordering("g", row.key, metric, ref, mine) if ref < mine
                       else Ordering(row.key, "g", metric, mine, ref))
    b, c = ABLATION_BY_KEY["b"], ABLATION_BY_KEY["c"]
    out += [Ordering("c", "b", "chamfer_human", c.smpl, b.smpl),
            Ordering("c", "b", "chamfer_object", c.object, b.object)]
    return out


def table1_orderings() -> list[Ordering]:
    chore, phosa = TABLE1["chore"], TABLE1["phosa"]
    return [Ordering("chore", "phosa", "chamfer_human", chore[0], phosa[0]),
            Ordering("chore", "phosa", "chamfer_object", chore[2], phosa[2])]


def table2_orderings() -> list[Ordering]:
    out = []
    for other in ("mocap", "phosa"):
        for i, metric in enumerate(("v2v_human", "chamfer_human_body")):
            out.append(Ordering("chore", other, metric, TABLE2["chore"][i], TABLE2[other][i]))
    return out
