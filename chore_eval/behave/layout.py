"""The layout of a BEHAVE-format root: sequences, their ``info.json``, frames and per-view files.

Listing never decodes an image: sequences and frames come from directory listings and small JSON
files only. Paths in ``info.json`` are relative to the sequence folder (absolute ones are accepted);
when such a path does not exist the standard place under the root is used instead.
"""

from __future__ import annotations

import functools
import os
import re
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from chore_eval.behave.calibration import ViewCalibration, load_calibration
from chore_eval.behave.errors import BehaveFormatError, NotBehaveRootError
from chore_eval.behave.readers import read_json
from chore_eval.behave.templates import ObjectTemplate, load_template

__all__ = [
    "BehaveRoot", "SequenceInfo", "FrameRef", "VIEW_KINDS", "view_file_candidates", "pick_view_file",
    "parse_frame_time", "gender_from_subject", "DEFAULT_KINECTS", "PERSON_FIT_DIR", "OBJECT_FIT_DIR",
    "shared_root",
]

DEFAULT_KINECTS = (0, 1, 2)  # what BEHAVE means when info.json has no "kinects"
PERSON_FIT_DIR = "fit02"
OBJECT_FIT_DIR = "fit01"

#: Per-view file suffixes by kind, in order of preference (``k{k}.<suffix>``).
VIEW_KINDS: dict[str, tuple[str, ...]] = {
    "color": ("color.jpg", "color.png"),
    "depth": ("depth.png",),
    "person_mask": ("person_mask.jpg", "person_mask.png"),
    "obj_mask": ("obj_rend_mask.jpg", "obj_rend_mask.png", "obj_mask.jpg", "obj_mask.png"),
    "obj_full": ("obj_rend_full.jpg", "obj_rend_full.png"),
    "openpose": ("color.json",),
    "mocap_json": ("mocap.json",),
    "mocap_ply": ("mocap.ply",),
}

_SUBJECT = re.compile(r"^Sub(\d+)$", re.IGNORECASE)


@functools.lru_cache(maxsize=1024)
def view_file_candidates(kind: str, kinect: int) -> tuple[str, ...]:
    """File names that may hold ``kind`` for Kinect ``kinect``, preferred first."""
    if kind not in VIEW_KINDS:
        raise ValueError(f"unknown view file kind '{kind}' (one of {', '.join(VIEW_KINDS)})")
    return tuple(f"k{kinect}.{suffix}" for suffix in VIEW_KINDS[kind])


def pick_view_file(kind: str, kinect: int, exists: Callable[[str], bool]) -> str:
    """The first candidate name for which ``exists(name)`` holds, else the preferred name."""
    candidates = view_file_candidates(kind, kinect)
    for name in candidates:
        if exists(name):
            return name
    return candidates[0]


def parse_frame_time(name: str) -> float | None:
    """Seconds encoded in a frame folder name (``t0003.000`` → 3.0), or None for other names."""
    if len(name) < 2 or name[0] != "t" or "." not in name:
        return None
    try:
        return float(name[1:])
    except ValueError:
        return None


def gender_from_subject(subject: str) -> str | None:
    """BEHAVE's subject genders: Sub01..Sub05 male, Sub06..Sub08 female; None for other ids."""
    match = _SUBJECT.match(subject)
    if not match:
        return None
    number = int(match.group(1))
    if 1 <= number <= 5:
        return "male"
    if 6 <= number <= 8:
        return "female"
    return None


@dataclass(eq=False)
class FrameRef:
    """One frame folder (``t0003.000``) of a sequence; paths only, nothing is read."""

    sequence: SequenceInfo
    name: str
    path: Path

    @property
    def time(self) -> float:
        """The frame's time in seconds."""
        value = parse_frame_time(self.name)
        return float("nan") if value is None else value

    def view_file(self, kind: str, kinect: int) -> Path:
        """Path of the ``kind`` file of Kinect ``kinect`` (see :data:`VIEW_KINDS`); may not exist."""
        return self.path / pick_view_file(kind, kinect, lambda name: (self.path / name).is_file())

    def person_fit_relpaths(self) -> tuple[str, str]:
        """(pkl, ply) of the GT SMPL-H fit relative to the frame folder."""
        return (f"person/{PERSON_FIT_DIR}/person_fit.pkl", f"person/{PERSON_FIT_DIR}/person_fit.ply")

    def object_fit_relpaths(self) -> tuple[str, str]:
        """(pkl, ply) of the GT object fit relative to the frame folder."""
        name = self.sequence.object
        return (f"{name}/{OBJECT_FIT_DIR}/{name}_fit.pkl", f"{name}/{OBJECT_FIT_DIR}/{name}_fit.ply")

    def person_fit_paths(self) -> tuple[Path, Path]:
        """(pkl, ply) of the GT SMPL-H fit: ``person/fit02/person_fit.{pkl,ply}``."""
        pkl, ply = self.person_fit_relpaths()
        return self.path / pkl, self.path / ply

    def object_fit_paths(self) -> tuple[Path, Path]:
        """(pkl, ply) of the GT object fit: ``<object>/fit01/<object>_fit.{pkl,ply}``."""
        pkl, ply = self.object_fit_relpaths()
        return self.path / pkl, self.path / ply


@dataclass(eq=False)
class SequenceInfo:
    """A sequence folder ``<Date>_<Sub>_<object>[_<suffix>]`` and its ``info.json``.

    ``kinects`` defaults to [0, 1, 2] when ``info.json`` has none; ``gender`` comes from ``info.json``,
    else from the subject id, else "neutral". ``info_error`` is set (and defaults used) when
    ``info.json`` exists but cannot be read.
    """

    name: str
    path: Path
    date: str
    subject: str
    object: str
    gender: str
    kinects: list[int]
    split: str | None
    config_dir: Path
    intrinsic_dir: Path
    empty_dir: Path | None = None
    info: dict[str, Any] = field(default_factory=dict)
    info_error: str | None = None

    def frames(self) -> list[FrameRef]:
        """Frame folders (any ``t<seconds>`` name), sorted by time; listing only."""
        found = []
        with os.scandir(self.path) as entries:
            for entry in entries:
                time = parse_frame_time(entry.name)
                if time is not None and entry.is_dir():
                    found.append((time, entry.name))
        found.sort()
        return [FrameRef(self, name, self.path / name) for _, name in found]

    def frame(self, name: str) -> FrameRef:
        """The frame folder ``name`` (it may not exist)."""
        return FrameRef(self, name, self.path / name)


def _resolve_dir(seq_path: Path, value: Any, default: Path) -> Path:
    if isinstance(value, str) and value:
        candidate = Path(os.path.normpath(seq_path / value))
        if candidate.is_dir():
            return candidate
    return default


def load_sequence_info(root: Path, seq_path: Path, split: str | None) -> SequenceInfo:
    """Build the :class:`SequenceInfo` of ``seq_path`` (info.json optional, see the class docstring)."""
    name = seq_path.name
    tokens = name.split("_")
    date = tokens[0]
    subject = tokens[1] if len(tokens) > 1 else ""
    info: dict[str, Any] = {}
    info_error = None
    info_path = seq_path / "info.json"
    if info_path.exists():
        try:
            loaded = read_json(info_path)
            if not isinstance(loaded, dict):
                raise BehaveFormatError(info_path, "bad content", "expected a JSON object")
            info = loaded
        except BehaveFormatError as exc:
            info_error = exc.reason(root)
    obj = info.get("cat") if isinstance(info.get("cat"), str) and info.get("cat") else None
    obj = obj or (tokens[2] if len(tokens) > 2 else "")
    gender = info.get("gender") if info.get("gender") in ("male", "female", "neutral") else None
    gender = gender or gender_from_subject(subject) or "neutral"
    kinects_value = info.get("kinects")
    kinects = list(DEFAULT_KINECTS)
    if kinects_value is not None:
        try:
            kinects = sorted({int(k) for k in kinects_value})
        except (TypeError, ValueError):
            bad = BehaveFormatError(info_path, "bad content", "'kinects' is not a list of ids")
            info_error = info_error or bad.reason(root)
    calibs = root / "calibs"
    config_dir = _resolve_dir(seq_path, info.get("config"), calibs / date / "config")
    intrinsic_dir = _resolve_dir(seq_path, info.get("intrinsic"), calibs / "intrinsics")
    empty_default = calibs / date / "background"
    empty_dir = _resolve_dir(seq_path, info.get("empty"), empty_default)
    return SequenceInfo(
        name=name, path=seq_path, date=date, subject=subject, object=obj, gender=gender, kinects=kinects,
        split=split, config_dir=config_dir, intrinsic_dir=intrinsic_dir,
        empty_dir=empty_dir if empty_dir.is_dir() else None, info=info, info_error=info_error,
    )


class BehaveRoot:
    """A BEHAVE-format dataset root (``sequences/``, ``calibs/``, ``objects/``, optional ``split.json``)."""

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path).expanduser().resolve()
        for required in ("sequences", "calibs"):
            if not (self.path / required).is_dir():
                raise NotBehaveRootError(f"{path}: not a BEHAVE root (no {required}/ folder)")
        self._sequences: list[SequenceInfo] | None = None
        self._split: dict[str, list[str]] | None = None
        self._templates: dict[str, ObjectTemplate] = {}
        self._calibrations: dict[tuple[Path, Path, int], ViewCalibration] = {}

    def __repr__(self) -> str:
        return f"BehaveRoot({str(self.path)!r})"

    def split(self) -> dict[str, list[str]]:
        """``split.json`` as {"train": [...], "test": [...]}; {} when the file is absent."""
        if self._split is None:
            path = self.path / "split.json"
            if not path.exists():
                self._split = {}
            else:
                data = read_json(path)
                if not isinstance(data, dict) or not all(
                    isinstance(v, list) and all(isinstance(s, str) for s in v) for v in data.values()
                ):
                    raise BehaveFormatError(path, "bad content", "expected lists of sequence names")
                self._split = {str(k): list(v) for k, v in data.items()}
        return self._split

    def split_of(self, sequence_name: str) -> str | None:
        """"train", "test" or None (in neither list of ``split.json``)."""
        split = self.split()
        for key in ("train", "test"):
            if sequence_name in split.get(key, ()):
                return key
        return None

    def sequences(self) -> list[SequenceInfo]:
        """Every sequence folder, sorted by name."""
        if self._sequences is None:
            seq_dir = self.path / "sequences"
            with os.scandir(seq_dir) as entries:
                names = sorted(e.name for e in entries if e.is_dir() and not e.name.startswith("."))
            self._sequences = [
                load_sequence_info(self.path, seq_dir / name, self.split_of(name)) for name in names
            ]
        return self._sequences

    def sequence(self, name: str) -> SequenceInfo:
        """The sequence called ``name``."""
        for info in self.sequences():
            if info.name == name:
                return info
        raise BehaveFormatError(self.path / "sequences" / name, "missing", "no such sequence")

    def template(self, object_name: str) -> ObjectTemplate:
        """The simplified template of ``object_name`` (cached)."""
        if object_name not in self._templates:
            self._templates[object_name] = load_template(self.path, object_name)
        return self._templates[object_name]

    def calibration(self, sequence_info: SequenceInfo, kinect: int) -> ViewCalibration:
        """Calibration of Kinect ``kinect`` on the sequence's date (cached)."""
        key = (sequence_info.intrinsic_dir, sequence_info.config_dir, int(kinect))
        if key not in self._calibrations:
            self._calibrations[key] = load_calibration(*key)
        return self._calibrations[key]



@functools.lru_cache(maxsize=8)
def shared_root(path: str) -> BehaveRoot:
    """The :class:`BehaveRoot` at ``path``, opened once per process (its sequence list, calibrations and
    templates are cached on it): what workers that read many frames of the same roots use."""
    return BehaveRoot(path)
