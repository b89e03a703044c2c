"""A resumable run of documented stages: a state file, input fingerprints, console capture.

A :class:`Stage` is one step: what it depends on (``inputs``, evaluated when the stage is reached, so
it may read what earlier stages made), how to do it (``execute``, returning a note, or raising
:class:`StageFailed`) and where its output goes. :meth:`StageRunner.run` runs a list of them in order
and keeps, in its state file (JSON, written atomically after every change)::

    {"stages": {name: {"fingerprint": str, "inputs": {...}, "status": "started" | "done" | "failed",
                       "note": str, "seconds": float, "units": int, "failed_views": int}}}

(the last four once the stage has ended). The fingerprint is :func:`fingerprint` of the inputs. A stage
is **skipped** when it finished with the same fingerprint, no failed views and its output is still
there; an unfinished or changed one runs again. A *guarded* stage (its output is resumed piece by piece,
so it must not mix configurations) whose recorded fingerprint differs and whose output exists is
refused unless the runner overwrites, which removes that output first. A stage whose dependency did not
finish is *not run* (:class:`StageSkipped`); a stage that fails records its error and the run goes on,
or, for a runner that stops on failure, the run ends there with the runner's :class:`StageError`.

Before each stage the runner prints ``== [i/n] NAME``, after it the note (failures on stderr; a skipped
stage says so, with the note of the run that made it) and
``NAME: i/n stages, ELAPSED elapsed, about ETA left``; the ETA uses each kind's measured seconds per unit
of work once a stage of the kind has run, the given priors before.

Commands: :func:`run_command` prints a command line (``$ program args``) and runs it with a
:data:`CommandRunner`, by default :func:`run_console` (a toolkit console script in this process, with
its stderr passed through and its last error line kept; anything else as a child process).
"""

from __future__ import annotations

import contextlib
import hashlib
import io
import json
import shlex
import shutil
import subprocess
import sys
import time
from collections import deque
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from chore_eval.common.atomic import write_json_atomic
from chore_eval.common.plugins import console_main
from chore_eval.common.provenance import changed_settings

#: Runs one command: (program, arguments) → (exit status, its error line or "").
CommandRunner = Callable[[str, Sequence[str]], tuple[int, str]]


#: Options that say where and on how many workers a command runs, not what it computes: left out of a
#: stage's fingerprint (the outputs are the same bytes with any of them).
EXECUTION_OPTIONS = ("--workers", "--executor", "--ray-address")


def without_options(argv: Sequence[str], names: Sequence[str] = EXECUTION_OPTIONS) -> list[str]:
    """``argv`` without each option of ``names`` and the value after it (``--workers 2``)."""
    kept: list[str] = []
    skip = False
    for token in argv:
        if skip or token in names:
            skip = not skip and token in names
            continue
        kept.append(token)
    return kept


class StageError(ValueError):
    """The run cannot go on (an unreadable state file, an output made with other inputs); one line."""


class StageFailed(RuntimeError):
    """A stage could not do its work; the message says why (the run goes on)."""


class StageSkipped(RuntimeError):
    """A stage cannot run (a checkpoint is missing, an earlier stage failed); the message says why."""


@dataclass
class Stage:
    """One step of a run. ``units`` is its amount of work (views, steps; for the ETA) and ``kind`` names
    its rate; ``inputs`` is evaluated when the stage is reached; ``execute`` returns a note (or raises
    :class:`StageFailed`); ``then``, when given, makes the stages after this one once it has run (e.g.
    with counts known only now)."""

    name: str
    kind: str
    units: int
    inputs: Callable[[], dict[str, Any]]
    execute: Callable[[], str]
    output: Path | None = None
    depends: tuple[str, ...] = ()
    guarded: bool = False  # True: outputs are resumed piece by piece, so a changed fingerprint is refused
    then: Callable[[], list[Stage]] | None = None


def fingerprint(inputs: dict[str, Any]) -> str:
    """16 hex digits of the SHA-256 of ``inputs`` as sorted JSON (anything not JSON as its ``str``)."""
    return hashlib.sha256(json.dumps(inputs, sort_keys=True, default=str).encode()).hexdigest()[:16]


def duration(seconds: float) -> str:
    """``seconds`` for a progress line: ``42s``, ``3m07s`` or ``2h05m``."""
    seconds = int(round(seconds))
    if seconds < 60:
        return f"{seconds}s"
    minutes, seconds = divmod(seconds, 60)
    if minutes < 60:
        return f"{minutes}m{seconds:02d}s"
    hours, minutes = divmod(minutes, 60)
    return f"{hours}h{minutes:02d}m"


class StageRunner:
    """Runs (or resumes) stages, recording them in ``state_path`` (see the module docstring).

    ``name`` prefixes its progress lines; ``prior_seconds`` are seconds per unit of work on one core per
    kind, before one has been measured; a stage whose kind (before any ``:``) is in ``parallel_kinds``
    runs ``workers`` units at once; ``error`` is the :class:`StageError` type it raises; ``on_save`` runs
    after every write of the state file (to write a run's other records beside it); ``redo`` ends the
    message that refuses a guarded output (how to make it again); ``stop_on_failure``: a failed stage
    ends the run (``error`` naming it and its note) instead of letting the others go on."""

    def __init__(self, state_path: Path, name: str, *, overwrite: bool = False,
                 prior_seconds: Mapping[str, float] | None = None, parallel_kinds: tuple[str, ...] = (),
                 workers: int = 1, error: type[StageError] = StageError,
                 on_save: Callable[[], None] | None = None,
                 redo: str = "pass --overwrite to redo it, or use another -o", stop_on_failure: bool = False):
        self.state_path, self.name, self.overwrite = state_path, name, overwrite
        self.redo, self.stop_on_failure = redo, stop_on_failure
        self.prior_seconds = dict(prior_seconds or {})
        self.parallel_kinds, self.workers, self.error, self.on_save = parallel_kinds, workers, error, on_save
        self.state: dict[str, Any] = {"stages": {}}
        self.status: dict[str, str] = {}  # stage name → done | skipped | failed | not run
        self.notes: dict[str, str] = {}
        self.measured: dict[str, float] = {}  # kind → seconds per unit of work on one core
        self.failed_views: dict[str, int] = {}  # stage → pieces that failed in its last run (retried)

    def load(self) -> None:
        """Read the state file when there is one (``error`` when it is unreadable)."""
        if self.state_path.is_file():
            try:
                self.state = json.loads(self.state_path.read_text(encoding="utf-8"))
            except ValueError as exc:
                raise self.error(f"{self.state_path}: unreadable ({exc}); remove it to start over") from None
        self.state.setdefault("stages", {})

    def save(self) -> None:
        """Write the state file (atomically), then ``on_save``."""
        write_json_atomic(self.state_path, self.state)
        if self.on_save is not None:
            self.on_save()

    def recorded_fingerprint(self, stage: str) -> str | None:
        """The fingerprint the state file records for ``stage`` (None before it first ran)."""
        entry = self.state["stages"].get(stage)
        return entry.get("fingerprint") if entry else None

    def parallel(self, stage: Stage) -> int:
        """How many units of ``stage`` run at once (its processes)."""
        if stage.kind.split(":")[0] not in self.parallel_kinds:
            return 1
        return min(self.workers, max(1, stage.units))

    def remaining(self, stages: Sequence[Stage], start: int) -> float:
        """Estimated seconds for ``stages[start:]`` that have not finished."""
        total = 0.0
        for stage in stages[start:]:
            if self.state["stages"].get(stage.name, {}).get("status") == "done":
                continue
            per_unit = self.measured.get(stage.kind, self.prior_seconds.get(stage.kind, 1.0))
            total += per_unit * max(1, stage.units) / self.parallel(stage)
        return total

    def finished(self, stage: Stage, inputs: dict[str, Any] | None = None) -> bool:
        """Whether a run skips ``stage``: it finished with the fingerprint of ``inputs`` (default: its own,
        evaluated now), no failed views (those are tried again) and its output is still there."""
        entry = self.state["stages"].get(stage.name)
        current = fingerprint(stage.inputs() if inputs is None else inputs)
        return bool(entry) and entry.get("fingerprint") == current and entry.get("status") == "done" \
            and not entry.get("failed_views") and (stage.output is None or stage.output.exists())

    def run_stage(self, stage: Stage) -> None:
        """Run ``stage`` unless it is finished (see the module docstring); records its status and note."""
        for dependency in stage.depends:
            if self.status.get(dependency, "done") not in ("done", "skipped"):
                raise StageSkipped(f"{dependency} {self.status[dependency]}")
        inputs = stage.inputs()
        current = fingerprint(inputs)
        entry = self.state["stages"].get(stage.name)
        if entry and entry.get("fingerprint") != current and stage.guarded and stage.output is not None \
                and stage.output.exists():
            if not self.overwrite:
                changed = changed_settings(entry.get("inputs", {}), inputs)
                raise self.error(f"{stage.output} was made with another configuration (changed: "
                                 f"{', '.join(changed) or 'unknown'}): {self.redo}")
            shutil.rmtree(stage.output)
        if self.finished(stage, inputs):
            self.status[stage.name] = "skipped"
            self.notes[stage.name] = entry.get("note", "")
            return
        self.state["stages"][stage.name] = {"fingerprint": current, "inputs": inputs, "status": "started"}
        self.save()
        started = time.monotonic()
        try:
            note = stage.execute()
        except StageFailed as exc:
            self.state["stages"][stage.name].update(status="failed", note=str(exc))
            self.status[stage.name], self.notes[stage.name] = "failed", str(exc)
            self.save()
            return
        seconds = time.monotonic() - started
        self.measured[stage.kind] = seconds * self.parallel(stage) / max(1, stage.units)
        self.state["stages"][stage.name].update(status="done", note=note, seconds=round(seconds, 2),
                                                units=stage.units,
                                                failed_views=self.failed_views.get(stage.name, 0))
        self.status[stage.name], self.notes[stage.name] = "done", note
        self.save()

    def run(self, stages: list[Stage]) -> None:
        """Run (or resume) ``stages`` in order, printing each one's header, note and the progress."""
        began = time.monotonic()
        index = 0
        while index < len(stages):
            stage = stages[index]
            print(f"\n== [{index + 1}/{len(stages)}] {stage.name}", flush=True)
            try:
                self.run_stage(stage)
            except StageSkipped as exc:
                self.status[stage.name], self.notes[stage.name] = "not run", str(exc)
            status, note = self.status[stage.name], self.notes.get(stage.name, "")
            if note or status == "skipped":
                print(f"{self.name}: {stage.name} {status}" + (f": {note}" if note else ""), flush=True,
                      file=sys.stderr if status in ("failed", "not run") else sys.stdout)
            if status == "failed" and self.stop_on_failure:
                raise self.error(f"stage {stage.name} failed: {note}")
            if stage.then is not None and status == "done":
                stages = stages[:index + 1] + stage.then()
            index += 1
            left = self.remaining(stages, index)
            print(f"{self.name}: {index}/{len(stages)} stages, {duration(time.monotonic() - began)} elapsed"
                  + (f", about {duration(left)} left" if index < len(stages) else ""), flush=True)


# ---- commands ------------------------------------------------------------------------------------------

class _Tail(io.TextIOBase):
    """A stderr that passes everything through and keeps the last lines (for the error of a stage)."""

    def __init__(self, stream: Any):
        self.stream = stream
        self.lines: deque[str] = deque(maxlen=40)
        self._partial = ""

    def write(self, text: str) -> int:
        self.stream.write(text)
        parts = (self._partial + text).replace("\r", "\n").split("\n")
        self._partial = parts.pop()
        self.lines.extend(p for p in parts if p.strip())
        return len(text)

    def flush(self) -> None:
        self.stream.flush()

    def isatty(self) -> bool:
        return bool(getattr(self.stream, "isatty", lambda: False)())

    def error(self) -> str:
        for line in reversed(self.lines):
            if "error:" in line:
                return line.strip()
        return self.lines[-1].strip() if self.lines else ""


def run_console(program: str, argv: Sequence[str], catch: bool = True) -> tuple[int, str]:
    """Run a command: a toolkit console script (found by its entry point) in this process, anything else
    (``python -m ...`` from a recipe) as a child process. Returns (exit status, its error line or '').
    An exception in a console script is exit status 1 with its error line, or, with ``catch`` False,
    goes on up (a bug then stops the caller with its traceback)."""
    try:
        main = console_main(program)
    except LookupError:
        return _run_process(program, argv)
    tail = _Tail(sys.stderr)
    with contextlib.redirect_stderr(tail):
        try:
            status = main(list(argv))
        except SystemExit as exc:  # argparse errors
            status = exc.code if isinstance(exc.code, int) else 2
        except Exception as exc:  # a bug in a stage must not end the whole run
            if not catch:
                raise
            print(f"{program}: error: {type(exc).__name__}: {exc}", file=sys.stderr)
            status = 1
    return int(status or 0), (tail.error() if status else "")


def _run_process(program: str, argv: Sequence[str]) -> tuple[int, str]:
    try:  # output passes through (progress bars stay live); the error is named by its status
        done = subprocess.run([program, *argv], check=False)
    except OSError as exc:
        return 127, f"{program}: {exc}"
    return done.returncode, (f"{Path(program).name} {' '.join(argv[:2])} exited with status "
                             f"{done.returncode}" if done.returncode else "")


def command_line(program: str, argv: Sequence[str]) -> str:
    """The line printed before a command runs: ``$ program args`` (shell-quoted)."""
    return f"$ {program} {shlex.join(argv)}"


def run_command(runner: CommandRunner, program: str, argv: Sequence[str], allow: tuple[int, ...] = ()) -> int:
    """Print :func:`command_line` and run the command with ``runner``; its exit status (0 or one of
    ``allow``), else :class:`StageFailed` with its error line."""
    print(command_line(program, argv), flush=True)
    status, error = runner(program, argv)
    if status and status not in allow:
        raise StageFailed(error or f"{program} exited with status {status}")
    return status
