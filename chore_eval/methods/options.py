"""What ``chore-eval run`` is asked to do besides the method's own options: :class:`RunOptions`."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from pathlib import Path

from chore_eval.behave.demo_layout import DEMO_KINECT, PhotoSet
from chore_eval.common.parallel import ExecutionOptions

__all__ = ["SPLITS", "RunOptions"]

#: The sequences a run may cover (``split.json``'s test or train sequences, or all of them).
SPLITS = ("test", "train", "all")


@dataclass(frozen=True)
class RunOptions:
    """What ``chore-eval run`` was asked to do, besides the method's own options: method ``method`` on
    the views ``kinect`` of the ``split`` sequences ("test", "train" or "all") of ``gt_root``, or on the
    ``photos`` (CHORE's demo layout, view 1; then ``gt_root`` is None and ``split`` unused), writing under
    ``output``; ``seed`` seeds every view's generator; ``execution`` how views are spread;
    ``overwrite`` redo every view of an ``output`` that holds another run's predictions (by default
    that is refused, and an output made with the same settings is resumed)."""

    method: str
    gt_root: Path | None
    output: Path
    split: str = "test"
    kinect: int = 1
    seed: int = 0
    execution: ExecutionOptions = field(default_factory=ExecutionOptions)
    photos: PhotoSet | None = None
    overwrite: bool = False

    def __post_init__(self) -> None:
        if self.split not in SPLITS:
            raise ValueError(f"unknown split {self.split!r}; expected one of {', '.join(SPLITS)}")
        if (self.gt_root is None) == (self.photos is None):
            raise ValueError("a run reads either a BEHAVE-format dataset or photos (--images), not both")
        if self.photos is not None and self.kinect != DEMO_KINECT:
            raise ValueError(f"photos in CHORE's demo layout are view {DEMO_KINECT} (k{DEMO_KINECT}.*), "
                             f"not view {self.kinect}")

    def absolute(self) -> RunOptions:
        """These options with absolute paths: the views may run in workers on other machines, in other
        folders."""
        def resolve(path: Path | None) -> Path | None:
            return None if path is None else Path(path).expanduser().resolve()

        photos = self.photos if self.photos is None else dataclasses.replace(
            self.photos, images=resolve(self.photos.images), templates=resolve(self.photos.templates))
        return dataclasses.replace(self, gt_root=resolve(self.gt_root), output=resolve(self.output),
                                   photos=photos)
