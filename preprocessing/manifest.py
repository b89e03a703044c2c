"""``OUT/manifest.csv``: one row per (item, variant) with its status, reason, scale and time.

This run's rows are :class:`ManifestEntry` records (:meth:`ManifestEntry.to_row` gives the CSV row);
the rows of an earlier run are read back as strings (:func:`read_manifest`).
"""

from __future__ import annotations

import csv
import io
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from chore_eval.common.atomic import write_text_atomic

#: The columns of ``manifest.csv``, in order.
MANIFEST_COLUMNS = ("item", "sequence", "frame", "kinect", "variant", "status", "reason", "scale", "seconds")
#: What can happen to an (item, variant).
STATUSES = ("done", "skipped", "failed")


@dataclass(frozen=True)
class ManifestEntry:
    """What happened to one (item, variant) in this run: the item's sequence, frame and view (``kinect``
    None: a whole frame), its variant, ``status`` (one of :data:`STATUSES`) and ``reason``, the
    depth-aware ``scale`` (None when not made) and the ``seconds`` spent (None when not measured)."""

    sequence: str
    frame: str
    kinect: int | None
    variant: str
    status: str
    reason: str = ""
    scale: float | None = None
    seconds: float | None = None

    @property
    def item(self) -> str:
        """``<sequence>/<frame>[/k<kinect>]``."""
        return f"{self.sequence}/{self.frame}" + ("" if self.kinect is None else f"/k{self.kinect}")

    @property
    def key(self) -> tuple[str, str]:
        """(item, variant): its identity in the manifest (:func:`row_key` of its row)."""
        return self.item, self.variant

    def to_row(self) -> dict[str, Any]:
        """The manifest row (:data:`MANIFEST_COLUMNS`): "" for what is absent, the scale to 6 decimals,
        the seconds to 3."""
        return {
            "item": self.item,
            "sequence": self.sequence,
            "frame": self.frame,
            "kinect": "" if self.kinect is None else self.kinect,
            "variant": self.variant,
            "status": self.status,
            "reason": self.reason,
            "scale": "" if self.scale is None else round(float(self.scale), 6),
            "seconds": "" if self.seconds is None else round(self.seconds, 3),
        }


def row_key(row: dict) -> tuple[str, str]:
    """(item, variant): a row's identity in the manifest."""
    return str(row["item"]), str(row["variant"])


def write_manifest(path: str | Path, rows: Iterable[dict]) -> Path:
    """Write the rows sorted by (item, variant), atomically."""
    buffer = io.StringIO()
    writer = csv.DictWriter(buffer, fieldnames=MANIFEST_COLUMNS, lineterminator="\n", extrasaction="ignore")
    writer.writeheader()
    for row in sorted(rows, key=row_key):
        writer.writerow({key: "" if row.get(key) is None else row[key] for key in MANIFEST_COLUMNS})
    write_text_atomic(path, buffer.getvalue())
    return Path(path)


def read_manifest(path: str | Path) -> list[dict]:
    """Rows of an existing manifest as dicts of strings ([] when the file is absent).

    Raises ValueError naming the file when its header is not the manifest's.
    """
    path = Path(path)
    if not path.exists():
        return []
    with open(path, newline="", encoding="utf-8") as handle:
        reader = csv.DictReader(handle)
        if tuple(reader.fieldnames or ()) != MANIFEST_COLUMNS:
            raise ValueError(f"{path}: not a chore-prep manifest (columns {reader.fieldnames})")
        return list(reader)
