"""The prepared-item file: one compressed ``.npz`` per (variant, sequence, frame, view).

Written by ``chore-prep`` (:mod:`preprocessing`), read by training and held-out evaluation; the format
lives here, in the library, so both sides share one definition.

Integer arrays (image, labels) are deflated at zlib level 1 (2.5x cheaper than the default level 6, for
files 0.5 % larger); float arrays are stored uncompressed (noisy float32 shrinks by only ~7 % and
deflating it was most of an item's write time). ``np.load`` reads both, whatever the level.

Layout: ``PREP_ROOT/<variant>/<sequence>/<frame>/k<view>.npz``; ``PREP_ROOT/split.json`` lists the
sequences of each split. Keys (N query points, R the crop resolution; metres, the variant's frame):

=================  ===========  =======  ===============================================================
key                shape        dtype    meaning
=================  ===========  =======  ===============================================================
points             (N, 3)       float32  query points
udf_human          (N,)         float32  exact unsigned distance to the human mesh
udf_object         (N,)         float32  exact unsigned distance to the object mesh
parts              (N,)         uint8    part (0..13) of the body vertex nearest to the point
point_set          (N,)         uint8    which sigma set the point belongs to (index into ``sigmas``)
sigmas             (S,)         float64  the noise standard deviations of the sets
scale              ()           float64  factor applied (1 when none): GT vertex v ↦ scale·v + shift
shift              (3,)         float64  translation applied after scaling (zero except weak-perspective)
body_center        (3,)         float64  body centre (mid-hip) after the transform
object_offset      (3,)         float64  object vertex mean − body centre, after the transform
object_rotation    (3, 3)       float64  the object template's rotation in the view frame
pca_axes           (3, 3)       float64  PCA axes (rows) of the posed object vertices, data-based signs
crop               (3,)         float64  crop centre x, centre y, side, in original pixels
image              (5, R, R)    uint8    RGB (background zeroed), person mask, object mask (0/255)
K                  (3, 3)       float64  the view's colour intrinsics for the original image
=================  ===========  =======  ===============================================================

Each file also holds ``format_version`` (), int64 (:data:`ITEM_FORMAT_VERSION`), written by
:func:`write_item` and checked by :func:`load_item`; files of another version are refused with
:class:`ItemVersionError` (``chore-prep`` recomputes them on a re-run).
"""

from __future__ import annotations

import json
import zipfile
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from chore_eval.body.skeleton import NUM_PARTS
from chore_eval.common.atomic import save_npz_atomic

#: Version of the item content. An item without ``format_version`` is version 1.
ITEM_FORMAT_VERSION = 2
#: zlib level of the deflated entries (a level changes the bytes, never the arrays: no new version).
ITEM_DEFLATE_LEVEL = 1
#: What changed at each version (why an older item cannot be used).
FORMAT_CHANGES: dict[int, str] = {
    2: "pca_axes now use the data-based PCA sign rule of scikit-learn <= 1.4 (CHORE's), which turns "
    "with the object; version 1 made the largest entry of each axis positive",
}

#: key → (dtype, shape with "N"/"S"/"R" placeholders).
ITEM_SPEC: dict[str, tuple[np.dtype, tuple[int | str, ...]]] = {
    "points": (np.dtype(np.float32), ("N", 3)),
    "udf_human": (np.dtype(np.float32), ("N",)),
    "udf_object": (np.dtype(np.float32), ("N",)),
    "parts": (np.dtype(np.uint8), ("N",)),
    "point_set": (np.dtype(np.uint8), ("N",)),
    "sigmas": (np.dtype(np.float64), ("S",)),
    "scale": (np.dtype(np.float64), ()),
    "shift": (np.dtype(np.float64), (3,)),
    "body_center": (np.dtype(np.float64), (3,)),
    "object_offset": (np.dtype(np.float64), (3,)),
    "object_rotation": (np.dtype(np.float64), (3, 3)),
    "pca_axes": (np.dtype(np.float64), (3, 3)),
    "crop": (np.dtype(np.float64), (3,)),
    "image": (np.dtype(np.uint8), (5, "R", "R")),
    "K": (np.dtype(np.float64), (3, 3)),
}
ITEM_KEYS: tuple[str, ...] = tuple(ITEM_SPEC)


class ItemFormatError(ValueError):
    """A prepared item is missing, unreadable, or has a wrong key, shape, dtype or value."""


class ItemVersionError(ItemFormatError):
    """A prepared item written with another :data:`ITEM_FORMAT_VERSION`; ``version`` is the file's."""

    def __init__(self, source: str, version: int):
        self.version = version
        changes = "; ".join(
            f"format {v}: {FORMAT_CHANGES[v]}"
            for v in sorted(FORMAT_CHANGES)
            if min(version, ITEM_FORMAT_VERSION) < v <= max(version, ITEM_FORMAT_VERSION)
        )
        super().__init__(
            f"{source}: item format {version}, this toolkit reads format {ITEM_FORMAT_VERSION}"
            + (f" ({changes})" if changes else "")
            + "; re-run chore-prep on the same output folder to recompute it"
        )


@dataclass(frozen=True)
class ItemRef:
    """Where one prepared item lives."""

    variant: str
    sequence: str
    frame: str
    kinect: int
    path: Path


def item_path(prep_root: str | Path, variant: str, sequence: str, frame: str, kinect: int) -> Path:
    """``PREP_ROOT/<variant>/<sequence>/<frame>/k<kinect>.npz``."""
    return Path(prep_root) / variant / sequence / frame / f"k{int(kinect)}.npz"


def validate_item(item: dict[str, np.ndarray], source: str = "item") -> dict[str, np.ndarray]:
    """Check keys, dtypes, shapes and value ranges; return the arrays cast to the spec's dtypes.

    Raises :class:`ItemFormatError` naming ``source`` and the first problem found.
    """
    missing = [key for key in ITEM_KEYS if key not in item]
    if missing:
        raise ItemFormatError(f"{source}: missing key(s) {', '.join(missing)}")
    sizes: dict[str, int] = {}
    out: dict[str, np.ndarray] = {}
    for key, (dtype, shape) in ITEM_SPEC.items():
        value = np.asarray(item[key])
        if value.ndim != len(shape):
            raise ItemFormatError(f"{source}: {key} has shape {value.shape}, expected {_shape_text(shape)}")
        for dim, expected in zip(value.shape, shape, strict=True):
            if isinstance(expected, str):
                if sizes.setdefault(expected, dim) != dim:
                    raise ItemFormatError(
                        f"{source}: {key} has shape {value.shape}, expected {_shape_text(shape)} with "
                        f"{expected} = {sizes[expected]}"
                    )
            elif dim != expected:
                raise ItemFormatError(
                    f"{source}: {key} has shape {value.shape}, expected {_shape_text(shape)}"
                )
        if dtype.kind == "f":
            if value.dtype.kind not in "fiu":
                raise ItemFormatError(f"{source}: {key} has dtype {value.dtype}, expected {dtype}")
            if not np.all(np.isfinite(value)):
                raise ItemFormatError(f"{source}: {key} has non-finite values")
        elif value.dtype.kind not in "iu":
            raise ItemFormatError(f"{source}: {key} has dtype {value.dtype}, expected {dtype}")
        out[key] = value.astype(dtype, copy=False)
    raw_parts = np.asarray(item["parts"])
    if raw_parts.size and (int(raw_parts.min()) < 0 or int(raw_parts.max()) >= NUM_PARTS):
        raise ItemFormatError(f"{source}: parts has labels outside 0..{NUM_PARTS - 1}")
    if out["point_set"].size and int(out["point_set"].max()) >= len(out["sigmas"]):
        raise ItemFormatError(f"{source}: point_set indexes past the {len(out['sigmas'])} sigmas")
    if min(float(out["udf_human"].min(initial=0)), float(out["udf_object"].min(initial=0))) < 0:
        raise ItemFormatError(f"{source}: negative unsigned distances")
    if out["crop"][2] <= 0 or out["scale"] <= 0:
        raise ItemFormatError(f"{source}: crop side and scale must be positive")
    return out


def _shape_text(shape: tuple[int | str, ...]) -> str:
    return "(" + ", ".join(str(d) for d in shape) + ("," if len(shape) == 1 else "") + ")"


def write_item(path: str | Path, item: dict[str, np.ndarray]) -> Path:
    """Validate and write one item as a compressed npz (with ``format_version``), atomically
    (temporary name, then rename)."""
    path = Path(path)
    arrays = validate_item(item, source=str(path))
    version = np.int64(ITEM_FORMAT_VERSION)
    save_npz_atomic(path, compressed=True, compress_floats=False, deflate_level=ITEM_DEFLATE_LEVEL,
                    format_version=version, **arrays)
    return path


def load_item(path: str | Path) -> dict[str, np.ndarray]:
    """Read one prepared item back as a dict of arrays (keys and dtypes of :data:`ITEM_SPEC`).

    Raises :class:`ItemFormatError` naming the file when it is missing, truncated or malformed, and
    :class:`ItemVersionError` when it was written with another :data:`ITEM_FORMAT_VERSION`.
    """
    path = Path(path)
    try:
        with np.load(path, allow_pickle=False) as data:
            item = {key: data[key] for key in data.files}
    except FileNotFoundError:
        raise ItemFormatError(f"{path}: missing") from None
    except (OSError, ValueError, EOFError, zipfile.BadZipFile, KeyError) as exc:
        raise ItemFormatError(f"{path}: unreadable ({type(exc).__name__}: {exc})") from None
    version = np.asarray(item.pop("format_version", 1))
    if version.shape != () or version.dtype.kind not in "iu":
        raise ItemFormatError(f"{path}: format_version must be one integer, got {version!r}")
    if int(version) != ITEM_FORMAT_VERSION:
        raise ItemVersionError(str(path), int(version))
    return validate_item(item, source=str(path))


def read_splits(prep_root: str | Path) -> dict[str, list[str]]:
    """``PREP_ROOT/split.json``: split name → sequence names ({} when the file is absent)."""
    path = Path(prep_root) / "split.json"
    if not path.exists():
        return {}
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, json.JSONDecodeError) as exc:
        raise ItemFormatError(f"{path}: unreadable ({exc})") from None
    if not isinstance(data, dict) or not all(isinstance(v, list) for v in data.values()):
        raise ItemFormatError(f"{path}: expected an object of sequence-name lists")
    return {str(k): [str(s) for s in v] for k, v in data.items()}


def list_items(prep_root: str | Path, variant: str, split: str | None = None) -> list[ItemRef]:
    """Every prepared item of ``variant`` (optionally of one split), sorted by sequence, frame, view.

    Only complete files count: temporary ``.tmp-*`` files of a killed run are ignored.
    """
    base = Path(prep_root) / variant
    if not base.is_dir():
        raise ItemFormatError(f"{base}: no prepared items for variant {variant!r}")
    allowed: set[str] | None = None
    if split is not None:
        splits = read_splits(prep_root)
        if split not in splits:
            raise ItemFormatError(f"{Path(prep_root) / 'split.json'}: no split {split!r}")
        allowed = set(splits[split])
    refs = []
    for path in base.glob("*/*/k*.npz"):
        if path.name.startswith(".tmp-") or not path.stem[1:].isdigit():
            continue
        sequence, frame = path.parent.parent.name, path.parent.name
        if allowed is None or sequence in allowed:
            refs.append(ItemRef(variant, sequence, frame, int(path.stem[1:]), path))
    return sorted(refs, key=lambda r: (r.sequence, r.frame, r.kinect))


def iter_items(prep_root: str | Path, variant: str, split: str | None = None) -> Iterator[dict]:
    """Yield each item of :func:`list_items` loaded, with extra keys ``sequence``, ``frame``, ``kinect``
    and ``path``. One item in memory at a time."""
    for ref in list_items(prep_root, variant, split):
        item = load_item(ref.path)
        item.update(sequence=ref.sequence, frame=ref.frame, kinect=ref.kinect, path=ref.path)
        yield item
