"""``OUT/manifest.csv``: one row per (item, variant) with its status, reason, scale and time."""

from __future__ import annotations

import csv
import io
from collections.abc import Iterable
from pathlib import Path

from chore_eval.common.atomic import write_text_atomic

MANIFEST_COLUMNS = ("item", "sequence", "frame", "kinect", "variant", "status", "reason", "scale", "seconds")
STATUSES = ("done", "skipped", "failed")


def manifest_row(sequence: str, frame: str, kinect: int | None, variant: str, status: str, reason: str = "",
                 scale: float | None = None, seconds: float | None = None) -> dict:
    """One manifest row: the item ``<sequence>/<frame>[/k<kinect>]`` (no view: a whole frame), its
    variant and status, the reason, the depth-aware scale (6 decimals) and the seconds spent (3)."""
    item = f"{sequence}/{frame}" + ("" if kinect is None else f"/k{kinect}")
    return {
        "item": item,
        "sequence": sequence,
        "frame": frame,
        "kinect": "" if kinect is None else kinect,
        "variant": variant,
        "status": status,
        "reason": reason,
        "scale": "" if scale is None else round(float(scale), 6),
        "seconds": "" if seconds is None else round(seconds, 3),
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
