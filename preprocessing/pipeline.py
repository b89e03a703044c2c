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
import time
from dataclasses import dataclass
from pathlib import Path

from chore_eval.behave import BehaveFormatError, BehaveRoot, read_mesh
from chore_eval.common.atomic import write_json_atomic
from chore_eval.common.parallel import ExecutionOptions
from chore_eval.common.provenance import changed_settings, describe_changes, write_provenance
from chore_eval.model.items import read_splits
from preprocessing.manifest import ManifestEntry, read_manifest, row_key, write_manifest
from preprocessing.prepare import KEPT_REASON, RECOMPUTED_PREFIX, ItemTask, PrepConfig, prepare_item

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

    def describe(self) -> str:
        """The one-line summary ``chore-prep`` prints."""
        recomputed = f", {self.recomputed} recomputed from an older item format" if self.recomputed else ""
        return (f"chore-prep: {self.done} done ({self.kept} kept from an earlier run{recomputed}), "
                f"{self.skipped} skipped, {self.failed} failed; manifest {self.manifest}")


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
    changed = changed_settings({key: previous.get(key) for key in current}, current)  # new keys only
    if changed:
        what = describe_changes(previous, current, changed, width=200)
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


def _skip_entries(skip: PlannedSkip, variants: tuple[str, ...]) -> list[ManifestEntry]:
    return [ManifestEntry(skip.sequence, skip.frame, skip.kinect, variant, "skipped", skip.reason,
                          seconds=0.0) for variant in variants]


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
    execution: ExecutionOptions = ExecutionOptions(),  # noqa: B008 (frozen dataclass)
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
    workers = execution.worker_count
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
            "execution": execution.record(),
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
    current = [entry for skip in skips for entry in _skip_entries(skip, config.variants)]
    for skip in skips:
        _remove_skipped_outputs(out, skip, config.variants)
    keys = {entry.key for entry in current}
    keys |= {(task.item, variant) for task in tasks for variant in config.variants}
    carried = [row for row in previous if row_key(row) not in keys]  # items of other splits or views
    write_manifest(manifest_path, carried + [entry.to_row() for entry in current])

    last_write, write_cost = time.monotonic(), 0.0
    for index, result in execution.map(
        prepare_item, tasks, desc="chore-prep", unit="item", disable_progress=not progress
    ):
        if isinstance(result, BaseException):  # a worker died or could not run the task
            task = tasks[index]
            reason = f"{type(result).__name__}: {result}"
            result = [ManifestEntry(task.sequence, task.frame, task.kinect, v, "failed", reason)
                      for v in config.variants]
        current.extend(result)
        # Rewrite at most every MANIFEST_EVERY_S, and never spend more than ~5 % of the run on it.
        if time.monotonic() - last_write > max(MANIFEST_EVERY_S, 20 * write_cost):
            started = time.monotonic()
            write_manifest(manifest_path, carried + [entry.to_row() for entry in current])
            last_write = time.monotonic()
            write_cost = last_write - started
    write_manifest(manifest_path, carried + [entry.to_row() for entry in current])
    _remove_stray_temporaries(out, config.variants)  # of attempts whose worker died (Ray retries them)

    summary = PrepSummary(manifest=manifest_path)
    for entry in current:
        setattr(summary, entry.status, getattr(summary, entry.status) + 1)
        summary.kept += entry.status == "done" and entry.reason == KEPT_REASON
        summary.recomputed += entry.status == "done" and entry.reason.startswith(RECOMPUTED_PREFIX)
    return summary
