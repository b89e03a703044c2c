"""The resumable, parallel chore-prep run over a BEHAVE-format root.

``prepare_dataset`` plans the items from the dry-run inventory (bad items become ``skipped`` rows with
the inventory's reason), runs :func:`preprocessing.prepare.prepare_item` over a process pool with a
progress bar, and keeps ``OUT/manifest.csv`` current (rewritten atomically every few seconds and at the
end), plus ``OUT/provenance.json`` and ``OUT/split.json``. Item files are written atomically, so a
killed run leaves complete files (kept on the next run) and stray ``.tmp-*`` files (ignored, and
removed by the next run), never a half-written item. After a run the item files of the requested
variants are exactly the manifest's ``done`` rows: files of items now skipped or failed are removed.
"""

from __future__ import annotations

import json
import sys
import time
from argparse import Namespace
from dataclasses import dataclass
from pathlib import Path

from chore_eval.behave import BehaveFormatError, BehaveRoot, NotBehaveRootError, read_mesh
from chore_eval.common.atomic import write_json_atomic
from chore_eval.common.parallel import default_workers, parallel_map
from chore_eval.common.provenance import write_provenance
from chore_eval.model.items import read_splits
from chore_eval.model.variants import DEFAULT_Z0, parse_variants
from preprocessing.manifest import read_manifest, row_key, write_manifest
from preprocessing.prepare import KEPT_REASON, RECOMPUTED_PREFIX, ItemTask, PrepConfig, prepare_item
from preprocessing.queries import DEFAULT_SIGMAS
from preprocessing.targets import QuerySettings, parse_counts

MANIFEST_EVERY_S = 10.0


class PrepInputError(ValueError):
    """Bad options or an output folder that cannot be resumed with these settings."""


@dataclass
class PrepSummary:
    """Counts of manifest rows of this run by status; ``kept`` counts done rows whose file was kept,
    ``recomputed`` those whose existing file had an older item format."""

    done: int = 0
    skipped: int = 0
    failed: int = 0
    kept: int = 0
    recomputed: int = 0
    manifest: Path | None = None


@dataclass(frozen=True)
class PlannedSkip:
    """An inventory entry that is not an item (kinect None: the whole frame)."""

    sequence: str
    frame: str
    kinect: int | None
    reason: str


def plan_items(
    root: BehaveRoot, split: str = "all", kinects: list[int] | None = None, workers: int = 1
) -> tuple[list[tuple[str, str, int]], list[PlannedSkip]]:
    """Usable (sequence, frame, kinect) items and the skipped entries of the dry-run inventory."""
    from preprocessing.inventory import scan

    items, skips = [], []
    for sequence_scan in scan(root, split=split, kinects=kinects, workers=workers):
        name = sequence_scan.info.name
        items.extend((name, frame, int(kinect)) for frame, kinect in sequence_scan.items)
        skips.extend(
            PlannedSkip(name, entry["frame"], entry["kinect"], entry["reason"])
            for entry in sequence_scan.skipped
        )
    return items, skips


def _check_resumable(out: Path, config: PrepConfig, overwrite: bool) -> None:
    path = out / "provenance.json"
    if overwrite or not path.exists():
        return
    try:
        previous = json.loads(path.read_text(encoding="utf-8"))["config"]["content"]
    except (OSError, ValueError, KeyError, TypeError):
        raise PrepInputError(f"{path}: unreadable; use --overwrite or another output folder") from None
    current = config.content_settings()
    changed = [key for key in current if previous.get(key) != current[key]]
    if changed:
        what = ", ".join(f"{key} {previous.get(key)} → {current[key]}" for key in changed)
        raise PrepInputError(
            f"{out} was prepared with other settings ({what}); use --overwrite or another -o"
        )


def _preflight_body_model(root: BehaveRoot, item: tuple[str, str, int], part_labels: str | None) -> None:
    """Stop the run early, with one clear error, when the user's SMPL-H files are missing or the part
    file does not fit the body model: every item would fail the same way. Other problems of that item
    are left to the item itself."""
    from chore_eval.body import BodyModelNotFoundError, PartLabelsError, shared_body_model_for_mesh

    seq = root.sequence(item[0])
    _, ply = seq.frame(item[1]).person_fit_paths()
    try:
        vertices, _ = read_mesh(ply)
        shared_body_model_for_mesh(len(vertices), seq.gender, None, part_labels)
    except BodyModelNotFoundError as exc:
        raise PrepInputError(
            f"no body model for {ply} ({len(vertices)} vertices, {seq.gender}): {exc}"
        ) from None
    except PartLabelsError as exc:
        raise PrepInputError(f"--part-labels: {exc}") from None
    except (BehaveFormatError, ValueError):
        return


def _remove_skipped_outputs(out: Path, skip: PlannedSkip, variants: tuple[str, ...]) -> None:
    """Delete item files an earlier run made for what the inventory now skips (a frame-level skip
    covers every view of the frame)."""
    for variant in variants:
        folder = out / variant / skip.sequence / skip.frame
        pattern = "k*.npz" if skip.kinect is None else f"k{skip.kinect}.npz"
        for path in folder.glob(pattern):
            path.unlink(missing_ok=True)


def _skip_rows(skip: PlannedSkip, variants: tuple[str, ...]) -> list[dict]:
    item = f"{skip.sequence}/{skip.frame}" + ("" if skip.kinect is None else f"/k{skip.kinect}")
    return [
        {
            "item": item,
            "sequence": skip.sequence,
            "frame": skip.frame,
            "kinect": "" if skip.kinect is None else skip.kinect,
            "variant": variant,
            "status": "skipped",
            "reason": skip.reason,
            "scale": "",
            "seconds": 0.0,
        }
        for variant in variants
    ]


def _write_splits(out: Path, root: BehaveRoot, sequences: set[str]) -> None:
    splits = {key: set(value) for key, value in read_splits(out).items()}
    for info in root.sequences():
        if info.name in sequences and info.split is not None:
            splits.setdefault(info.split, set()).add(info.name)
    write_json_atomic(out / "split.json", {key: sorted(value) for key, value in sorted(splits.items())})


def _remove_stray_temporaries(out: Path, variants: tuple[str, ...]) -> None:
    """Delete the ``.tmp-*`` files a killed run left (one run per output folder at a time)."""
    strays = list(out.glob(".tmp-*"))
    for variant in variants:
        strays += (out / variant).glob("*/*/.tmp-*")
    for stray in strays:
        stray.unlink(missing_ok=True)


def prepare_dataset(
    root: str | Path,
    out: str | Path,
    config: PrepConfig = PrepConfig(),  # noqa: B008 (frozen dataclass)
    split: str = "all",
    kinects: list[int] | None = None,
    workers: int | None = None,
    overwrite: bool = False,
    progress: bool = True,
) -> PrepSummary:
    """Prepare every item of ``root`` (BEHAVE format) into ``out``; see the module docstring.

    Raises :class:`NotBehaveRootError` for a bad root and :class:`PrepInputError` for an output folder
    made with other settings (without ``overwrite``) or a missing body model.
    """
    behave = BehaveRoot(root)
    out = Path(out).expanduser().resolve()
    _check_resumable(out, config, overwrite)
    workers = default_workers() if workers is None else max(1, int(workers))
    items, skips = plan_items(behave, split, kinects, workers)
    if items:
        _preflight_body_model(behave, items[0], config.part_labels)
    out.mkdir(parents=True, exist_ok=True)
    write_provenance(
        out,
        {
            "root": str(behave.path),
            "split": split,
            "kinects": kinects,
            "variants": list(config.variants),
            "workers": workers,
            "overwrite": overwrite,
            "content": config.content_settings(),
        },
        seeds={"seed": config.seed},
    )
    _write_splits(out, behave, {s for s, _, _ in items} | {s.sequence for s in skips})
    _remove_stray_temporaries(out, config.variants)

    manifest_path = out / "manifest.csv"
    try:
        previous = read_manifest(manifest_path)
    except ValueError as exc:
        raise PrepInputError(str(exc)) from None
    tasks = [ItemTask(str(behave.path), str(out), s, f, k, config, overwrite) for s, f, k in items]
    current = [row for skip in skips for row in _skip_rows(skip, config.variants)]
    for skip in skips:
        _remove_skipped_outputs(out, skip, config.variants)
    keys = {row_key(row) for row in current}
    keys |= {(task.item, variant) for task in tasks for variant in config.variants}
    carried = [row for row in previous if row_key(row) not in keys]  # items of other splits or views
    write_manifest(manifest_path, carried + current)

    last_write, write_cost = time.monotonic(), 0.0
    for index, result in parallel_map(
        prepare_item, tasks, workers=workers, desc="chore-prep", unit="item", disable_progress=not progress
    ):
        if isinstance(result, BaseException):  # a worker died or could not run the task
            task = tasks[index]
            reason = f"{type(result).__name__}: {result}"
            result = [
                {
                    "item": task.item,
                    "sequence": task.sequence,
                    "frame": task.frame,
                    "kinect": task.kinect,
                    "variant": v,
                    "status": "failed",
                    "reason": reason,
                    "scale": "",
                    "seconds": "",
                }
                for v in config.variants
            ]
        current.extend(result)
        # Rewrite at most every MANIFEST_EVERY_S, and never spend more than ~5 % of the run on it.
        if time.monotonic() - last_write > max(MANIFEST_EVERY_S, 20 * write_cost):
            started = time.monotonic()
            write_manifest(manifest_path, carried + current)
            last_write = time.monotonic()
            write_cost = last_write - started
    write_manifest(manifest_path, carried + current)

    summary = PrepSummary(manifest=manifest_path)
    for row in current:
        setattr(summary, row["status"], getattr(summary, row["status"]) + 1)
        summary.kept += row["status"] == "done" and row["reason"] == KEPT_REASON
        summary.recomputed += row["status"] == "done" and row["reason"].startswith(RECOMPUTED_PREFIX)
    return summary


def config_from_args(args: Namespace) -> PrepConfig:
    """Build the :class:`PrepConfig` of chore-prep's options; ValueError for bad values."""
    counts = parse_counts(getattr(args, "points", None) or "10000,49000,50000")
    if len(counts) != len(DEFAULT_SIGMAS):
        raise ValueError(f"--points needs {len(DEFAULT_SIGMAS)} counts (one per sigma), got {len(counts)}")
    resolution = int(getattr(args, "resolution", 512) or 512)
    if resolution < 8:
        raise ValueError(f"--resolution must be at least 8, got {resolution}")
    z0 = float(getattr(args, "z0", DEFAULT_Z0) or DEFAULT_Z0)
    if z0 <= 0:
        raise ValueError(f"--z0 must be positive, got {z0}")
    return PrepConfig(
        variants=tuple(parse_variants(getattr(args, "variant", None) or "all")),
        z0=z0,
        queries=QuerySettings(counts=counts),
        resolution=resolution,
        seed=int(getattr(args, "seed", 0) or 0),
        part_labels=_part_labels_file(getattr(args, "part_labels", None)),
    )


def _part_labels_file(value: object) -> str | None:
    """--part-labels as an absolute path (workers may run elsewhere); ValueError when it is no file."""
    if value is None or value == "":
        return None
    path = Path(str(value)).expanduser().resolve()
    if not path.is_file():
        raise ValueError(f"--part-labels {value}: no such file")
    return str(path)


def _kinects(value: object) -> list[int] | None:
    if value is None or value == "":
        return None
    if isinstance(value, str):
        try:
            return sorted({int(v) for v in value.split(",") if v.strip()})
        except ValueError:
            raise ValueError(f"--kinects must be comma-separated ids, got {value!r}") from None
    return sorted({int(v) for v in value})  # type: ignore[union-attr]


def run_prep(args: Namespace) -> int:
    """chore-prep without --dry-run: prepare, print a summary; exit status 0, 1 (some items failed),
    or 2 (bad input, printed as one line)."""
    try:
        config = config_from_args(args)
        summary = prepare_dataset(
            args.root,
            args.out,
            config,
            split=getattr(args, "split", None) or "all",
            kinects=_kinects(getattr(args, "kinects", None)),
            workers=getattr(args, "workers", None),
            overwrite=bool(getattr(args, "overwrite", False)),
        )
    except (NotBehaveRootError, BehaveFormatError, PrepInputError, ValueError) as exc:
        print(f"chore-prep: error: {exc}", file=sys.stderr)
        return 2
    print(
        f"chore-prep: {summary.done} done ({summary.kept} kept from an earlier run"
        + (
            f", {summary.recomputed} recomputed from an older item format"
            if summary.recomputed
            else ""
        )
        + "), "
        f"{summary.skipped} skipped, {summary.failed} failed; manifest {summary.manifest}"
    )
    return 1 if summary.failed else 0
