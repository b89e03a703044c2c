"""The overlap rescue both object fitters share: a fit whose object silhouette misses its mask is fitted
again from the same start with the mask anchor on, and the better of the two is kept.

A miss is an IoU of the rendered object silhouette with the view's object mask below
:data:`~chore_eval.render.silhouette.LOW_OVERLAP_IOU` (:func:`chore_eval.render.silhouette.mask_overlap`, the
measure every run writes
to ``k<view>.overlap.json``). The second fit adds
:func:`~chore_eval.render.silhouette.mask_anchor_loss`, which reaches an object however far it has left
its mask's render box (``reports/object_overlap/README.md``: on the release's example photo both methods
lose the ball that way). A fit that lands is returned untouched, so the rescue changes nothing where the
methods already worked. The methods supply the fit, its IoU and the refit; this module makes the decision
and its record.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, TypeVar

from chore_eval.render.silhouette import LOW_OVERLAP_IOU

#: Which fit a rescue kept.
KEPT_FIRST, KEPT_RESCUED = "first", "rescued"

Fit = TypeVar("Fit")


@dataclass(frozen=True)
class OverlapRescue:
    """What the rescue did for one view.

    ``anchor`` the rescue's mask-anchor weight (0: the rescue is off, by option or because the anchor is
    on for every fit); ``ran`` whether the second fit ran; ``iou_before`` the first fit's IoU (None when
    the rescue is off or no IoU could be measured), ``iou_after`` the second fit's (None when it did not
    run); ``kept`` :data:`KEPT_FIRST` or :data:`KEPT_RESCUED`; ``reason`` why the rescue is off, if it is.
    """

    anchor: float
    ran: bool = False
    iou_before: float | None = None
    iou_after: float | None = None
    kept: str = KEPT_FIRST
    reason: str = ""
    threshold: float = LOW_OVERLAP_IOU

    @property
    def rescued(self) -> bool:
        """Whether the second fit was kept."""
        return self.kept == KEPT_RESCUED

    def to_json(self) -> dict[str, Any]:
        """The record in ``k<view>.overlap.json`` (``rescue``) and the method's fit record."""
        def rounded(value: float | None) -> float | None:
            return None if value is None else round(float(value), 4)

        record = {"enabled": self.anchor > 0, "ran": self.ran, "threshold": self.threshold,
                  "anchor": self.anchor, "iou_before": rounded(self.iou_before),
                  "iou_after": rounded(self.iou_after), "kept": self.kept, "rescued": self.rescued}
        return {**record, "reason": self.reason} if self.reason else record


def rescue_anchor(rescue: float, mask_anchor: float) -> tuple[float, str]:
    """(the rescue's anchor weight, why it is off): ``rescue`` (the method's ``--*-rescue`` weight, 0 off)
    unless an always-on ``mask_anchor`` > 0 already anchors every fit."""
    if mask_anchor > 0:
        return 0.0, "the mask anchor is on for every fit"
    if rescue <= 0:
        return 0.0, "switched off"
    return float(rescue), ""


def rescue_fit(first: Fit, iou: Callable[[Fit], float | None], refit: Callable[[float], Fit],
               anchor: float, reason: str = "", threshold: float = LOW_OVERLAP_IOU
               ) -> tuple[Fit, OverlapRescue]:
    """The fit to keep and the rescue's record.

    ``first`` the method's fit; ``iou(fit)`` its object silhouette's IoU with the object mask (None: not
    measurable, e.g. no mask); ``refit(anchor)`` the same fit from the same start with the mask anchor at
    weight ``anchor``; ``anchor`` 0 (with ``reason``) leaves the rescue off. A first fit at or above
    ``threshold`` (or unmeasurable) is kept as it is, and ``refit`` is not called; otherwise the refit is
    kept when its IoU is strictly higher.
    """
    if anchor <= 0:
        return first, OverlapRescue(0.0, reason=reason or "switched off", threshold=threshold)
    before = iou(first)
    if before is None or before >= threshold:
        return first, OverlapRescue(anchor, iou_before=before, threshold=threshold)
    second = refit(anchor)
    after = iou(second)
    better = after is not None and after > before
    record = OverlapRescue(anchor, ran=True, iou_before=before, iou_after=after,
                           kept=KEPT_RESCUED if better else KEPT_FIRST, threshold=threshold)
    return (second if better else first), record
