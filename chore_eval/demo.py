"""``make demo``: the main job on the embedded synthetic default, end to end, checked against the reference.

1. ``chore-synth``: a small synthetic BEHAVE-format dataset (free body model, all object categories).
2. ``chore-prep --dry-run`` then ``chore-prep``: the inventory and the depth-aware training items.
3. ``chore-eval --ablation``: the CHORE fitter's ablation rows a-g (from the committed checkpoints) and
   the baselines (FrankMocap, PHOSA-style, naive) on the test split (Kinect 1), scored, with the
   ablation table and Tables 1-2 in ``OUT/reports/ablation/``.
4. ``chore-eval run --method chore``: the CHORE fitter with every default, so with its default network
   (``depth-aware-1008``, also ablation row g's network; rows b and c run the two trained alike with it).
5. ``chore-eval score`` per method (the baselines from the ablation run, CHORE from step 4) and
   ``chore-eval report``: the comparison in ``OUT/reports/demo/``.
6. The comparison of every table with the committed reference (the repository's ``reports/demo/`` and
   ``reports/ablation/``): one verdict per table, identical, within tolerance or beyond it (then the
   largest differences and exit status 3); ``chore_eval.evaluation.reference_check``.

Everything goes under ``--out`` (default ``work-data/demo/``, git-ignored), never over committed files;
``--write-reference`` (``make reference``, for maintainers) writes the reports into the reference itself
with the machine they ran on. Each stage is a console script's ``main`` (found by its command name in
the toolkit's entry points, so the library does not import the ``preprocessing`` package it runs)
called with its argument list: the demo runs exactly the commands the documentation lists (printed
before each stage). Run as a script it first pins the kernel choices of :data:`PINNED_KERNELS`
(``docs/demo.md``).

**Resume.** The stages run on :class:`~chore_eval.common.stages.StageRunner`, its state in
``OUT/state.json``: each stage's fingerprint is its command's options (``--workers`` aside) and the
recorded fingerprints of the stages it reads (the dataset; a score, the run that predicted it, and the
digest of its ``run.json``; the report, the scores it combines) and, for every stage but the dataset's,
the digest of the toolkit's sources (:func:`~chore_eval.common.provenance.source_digest`). A re-run
skips a stage that finished with the same fingerprint and whose output is there, and runs the others,
each command resuming what it finds; the ablation runs again after one of its stages failed. A dataset
made with other options is refused, not written over. ``rm OUT/state.json`` makes every stage run again.
"""

from __future__ import annotations

import argparse
import functools
import json
import os
import sys
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

from chore_eval.common.atomic import write_json_atomic
from chore_eval.common.machine import cpu_flags, machine_record
from chore_eval.common.plugins import CONSOLE_SCRIPTS, EXIT_NOTHING_DONE, toolkit_packages
from chore_eval.common.provenance import file_sha256, source_digest
from chore_eval.common.stages import (
    CommandRunner,
    Stage,
    StageError,
    StageRunner,
    StageSkipped,
    run_command,
    run_console,
    without_options,
)
from chore_eval.evaluation.reference_check import (
    BEYOND,
    IDENTICAL,
    WITHIN,
    ReferenceCheckError,
    compare_reports,
    read_tolerances,
    verdict_lines,
)
from chore_eval.methods.registry import METHOD_GROUP
from chore_eval.model.precision import choose_precision

#: Human-only methods are scored with body-only Procrustes (the paper's Table 2); the others with the
#: paper's combined protocol.
HUMAN_ONLY_METHODS = ("mocap",)
#: The comparison's methods: the baselines' predictions come from the ablation run (``pred/<method>``),
#: CHORE's from its own run with the fitter's defaults.
DEMO_METHODS = ("mocap", "phosa", "naive", "chore")
#: Where everything the demo writes goes unless ``--out`` names another folder (git-ignored).
DEFAULT_OUT = Path("work-data/demo")
#: The committed reference: the repository's ``reports/`` (its ``demo/`` and ``ablation/``).
REFERENCE = Path(__file__).resolve().parents[1] / "reports"
#: The reference's tolerances per table and metric, beside its derivation (``demo/REFERENCE.md``).
TOLERANCE_FILE = "demo/tolerance.csv"
#: The machine a report folder was made on (:func:`chore_eval.common.machine.machine_record`).
MACHINE_FILE = "machine.json"
#: The run the reference is: its dataset's size and seed.
DEFAULTS = {"sequences": 8, "frames": 3, "seed": 0}
#: The demo's state file in its ``--out`` folder (:class:`~chore_eval.common.stages.StageRunner`).
STATE_FILE = "state.json"
#: Rough seconds of each kind of stage on a shared 2-core machine (``reports/setup/README.md``: about
#: 12 minutes in all, the ablation 11), for the progress lines' estimate only.
PRIOR_SECONDS = {"dataset": 30.0, "prep/validate": 5.0, "prep": 40.0, "ablation": 650.0, "pred/chore": 40.0,
                 "score": 5.0, "report": 20.0}
#: Exit status when a table differs from the reference beyond its tolerance.
EXIT_BEYOND = 3
#: Kernel choices the demo pins, each where the CPU has the instructions it needs (``/proc/cpuinfo``
#: flags), so that its numbers do not follow the code path the library would pick for the CPU:
#: ``variable: (flags needed, value)`` (measured in ``reports/demo/REFERENCE.md``).
PINNED_KERNELS: dict[str, tuple[frozenset[str], str]] = {
    "OPENBLAS_CORETYPE": (frozenset({"avx2", "fma"}), "Haswell"),
}


class DemoRun:
    """The demo's stages (the module docstring) into ``work`` on a
    :class:`~chore_eval.common.stages.StageRunner` whose state is ``work/state.json``: the ablation report
    goes to ``ablation_reports``, the comparison to ``reports``; ``runner`` runs each command."""

    def __init__(self, work: Path, reports: Path, ablation_reports: Path, sequences: int, frames: int,
                 seed: int, workers: int | None, runner: CommandRunner):
        self.work, self.reports, self.ablation_reports = work, reports, ablation_reports
        self.data, self.scores = work / "behave", work / "scores"
        self.sequences, self.frames, self.seed, self.runner = sequences, frames, seed, runner
        self.jobs = [] if workers is None else ["--workers", str(workers)]
        self.stage_runner = StageRunner(work / STATE_FILE, "demo", prior_seconds=PRIOR_SECONDS,
                                  redo=f"remove it to make it again, or use another --out than {work}",
                                  stop_on_failure=True)
        # A changed toolkit (the code of its commands and methods) runs every stage but the dataset's again.
        self.code = source_digest(toolkit_packages(CONSOLE_SCRIPTS, METHOD_GROUP))
        self.ablation_status = 0  # the ablation command's exit status (1: one of its stages failed)

    def plan(self) -> list[Stage]:
        """The stages in running order: the dataset, its validation and items, the ablation, CHORE's run,
        a score per method of :data:`DEMO_METHODS` and the report."""
        data, prep, seed = str(self.data), str(self.work / "prep"), str(self.seed)
        stages = [
            self._dataset_stage(),
            self._command("prep/validate", "chore-prep", [data, "--dry-run"]),
            self._command("prep", "chore-prep", [data, "-o", prep, "--seed", seed, *self.jobs],
                          self.work / "prep"),
            self._ablation_stage(),
            self._command("pred/chore", "chore-eval",
                          ["run", "--method", "chore", data, "-o", str(self.work / "chore"), "--seed", seed,
                           *self.jobs], self.work / "chore" / "run.json"),
        ]
        return stages + [self._score_stage(method) for method in DEMO_METHODS] + [self._report_stage()]

    def _command(self, name: str, program: str, argv: list[str], output: Path | None = None) -> Stage:
        """A stage that runs one command on the dataset (a fingerprint of its options and the dataset's)."""
        def execute() -> str:
            run_command(self.runner, program, argv)
            return ""

        return Stage(name, name, 1, lambda: {"argv": without_options(argv), "code": self.code,
                                             "dataset": self._recorded("dataset")},
                     execute, output, depends=("dataset",))

    def _recorded(self, stage: str) -> str | None:
        """The fingerprint the state file records for ``stage`` (a part of those of the stages reading it)."""
        return self.stage_runner.recorded_fingerprint(stage)

    def _dataset_stage(self) -> Stage:
        argv = [str(self.data), "--sequences", str(self.sequences), "--frames", str(self.frames),
                "--seed", str(self.seed), *self.jobs]

        def execute() -> str:
            if (self.data / "split.json").is_file():  # there, and not recorded as made otherwise
                return f"reusing the synthetic dataset in {self.data}"
            run_command(self.runner, "chore-synth", argv)
            return f"synthetic dataset written to {self.data}"

        # Guarded: a dataset made with other options is refused, not mixed with or written over.
        return Stage("dataset", "dataset", 1, lambda: {"argv": without_options(argv)}, execute, self.data,
                     guarded=True)

    def _ablation_stage(self) -> Stage:
        argv = ["--ablation", str(self.data), "-o", str(self.work / "ablation"), "--report-dir",
                str(self.ablation_reports), "--seed", str(self.seed), *self.jobs]

        def execute() -> str:
            self.ablation_status = run_command(self.runner, "chore-eval", argv, allow=(EXIT_NOTHING_DONE,))
            # A failed ablation stage: the demo goes on, exits 1, and runs the ablation again next time.
            self.stage_runner.failed_views["ablation"] = int(self.ablation_status == EXIT_NOTHING_DONE)
            if self.ablation_status:
                return f"one of its stages failed ({self.ablation_reports / 'ablation.md'} says which)"
            return ""

        return Stage("ablation", "ablation", 1,
                     lambda: {"argv": without_options(argv), "dataset": self._recorded("dataset"),
                             "code": self.code}, execute,
                     self.ablation_reports / "ablation.md", depends=("dataset",))

    def _score_stage(self, method: str) -> Stage:
        """Score ``method``'s predictions: the baselines' from the ablation run, CHORE's from its own."""
        made_by = "pred/chore" if method == "chore" else "ablation"
        pred = self.work / "chore" if method == "chore" else self.work / "ablation" / "pred" / method
        protocol = "body-only" if method in HUMAN_ONLY_METHODS else "chore-paper"
        argv = ["score", str(pred), "--gt", str(self.data), "--protocol", protocol, "--method", method,
                "-o", str(self.scores / method), *self.jobs]

        def inputs() -> dict[str, Any]:
            if not (pred / "run.json").is_file():
                raise StageSkipped(f"no {method} predictions ({pred}): left out of the comparison")
            return {"argv": without_options(argv), "pred": self._recorded(made_by),
                    "predicted": file_sha256(pred / "run.json"), "code": self.code}

        def execute() -> str:
            run_command(self.runner, "chore-eval", argv)
            return ""

        return Stage(f"scores/{method}", "score", 1, inputs, execute, self.scores / method,
                     depends=(made_by,))

    def _scored(self) -> list[str]:
        """The methods scored in this run, in :data:`DEMO_METHODS` order."""
        return [m for m in DEMO_METHODS if self.stage_runner.status.get(f"scores/{m}") in ("done", "skipped")]

    def _report_stage(self) -> Stage:
        def argv() -> list[str]:
            return ["report", *(str(self.scores / m) for m in self._scored()), "-o", str(self.reports)]

        def execute() -> str:
            run_command(self.runner, "chore-eval", argv())
            return ""

        def inputs() -> dict[str, Any]:
            return {"argv": argv(), "scores": {m: self._recorded(f"scores/{m}") for m in self._scored()},
                    "code": self.code}

        return Stage("report", "report", 1, inputs, execute, self.reports / "report.md")

    def run(self) -> int:
        """Run (or resume) every stage, then record the machine beside both reports; the ablation's exit
        status (1 when one of its stages failed). SystemExit naming the stage when another one fails."""
        self.work.mkdir(parents=True, exist_ok=True)
        try:
            self.stage_runner.load()
            self.stage_runner.run(self.plan())
        except StageError as exc:
            raise SystemExit(f"demo: {exc}") from None
        record = machine_record()
        record["network_precision"] = choose_precision("auto").describe()
        for folder in (self.reports, self.ablation_reports):
            write_json_atomic(folder / MACHINE_FILE, record)
        print(f"\ndemo: reports written to {self.reports / 'report.md'} and "
              f"{self.ablation_reports / 'ablation.md'}")
        return self.ablation_status


def run_demo(work: Path, reports: Path, ablation_reports: Path, sequences: int, frames: int, seed: int,
             workers: int | None, runner: CommandRunner | None = None) -> int:
    """Run (or resume) every stage into ``work``, write the ablation report to ``ablation_reports`` and
    the comparison to ``reports``; 1 when an ablation stage failed (its report says which), else 0.
    ``runner`` runs each command (default: the toolkit's console script in this process)."""
    runner = runner or functools.partial(run_console, catch=False)
    return DemoRun(work, reports, ablation_reports, sequences, frames, seed, workers, runner).run()


def _machine(folder: Path) -> str:
    try:
        record = json.loads((folder / MACHINE_FILE).read_text())
        return f"{record['cpu']} ({', '.join(record['instruction_sets']) or 'no AVX2'})"
    except (OSError, ValueError, KeyError, TypeError):
        return f"a CPU it does not record (no {MACHINE_FILE})"


def _reference_machines(reference: Path) -> str:
    """The CPU of the committed reference: one, or each folder's when ``demo/`` and ``ablation/`` were
    regenerated apart (``make reference`` writes both; a maintainer may commit only one)."""
    demo, ablation = _machine(reference / "demo"), _machine(reference / "ablation")
    return demo if demo == ablation else f"{demo} for demo/, {ablation} for ablation/"


def compare_with_reference(run_root: Path, reference: Path) -> int:
    """Print one verdict per table of ``run_root`` (holding ``demo/`` and ``ablation/``) against the
    committed ``reference``; :data:`EXIT_BEYOND` when a table differs beyond its tolerance, else 0."""
    tolerance_file = reference / TOLERANCE_FILE
    print(f"\n== compare with the committed reference {reference} (made on {_reference_machines(reference)}; "
          f"this run: {_machine(run_root / 'demo')})\ntolerances: {tolerance_file} (derived in "
          f"{reference / 'demo' / 'REFERENCE.md'})", flush=True)
    try:
        results = compare_reports(run_root, reference, read_tolerances(tolerance_file))
    except ReferenceCheckError as exc:
        print(f"demo: cannot compare with the reference: {exc}")
        return EXIT_BEYOND
    print("\n".join(verdict_lines(results)))
    counts = {v: sum(r.status == v for r in results) for v in (IDENTICAL, WITHIN, BEYOND)}
    summary = ", ".join(f"{n} {v}" for v, n in counts.items())
    if counts[BEYOND]:
        print(f"demo: these numbers do NOT match the committed reference ({summary}; the tables above "
              "list the largest differences)")
        return EXIT_BEYOND
    print(f"demo: these numbers match the committed reference ({summary} of {len(results)} tables)")
    return 0


def _inside(path: Path, folder: Path) -> bool:
    return path.resolve().is_relative_to(folder.resolve())


def pinned_kernels(flags: frozenset[str] | None, environ: Mapping[str, str]) -> dict[str, str]:
    """The :data:`PINNED_KERNELS` settings this CPU (its /proc/cpuinfo ``flags``) can take that
    ``environ`` does not set itself (a setting of the user's wins)."""
    return {key: value for key, (needs, value) in PINNED_KERNELS.items()
            if key not in environ and flags is not None and needs <= flags}


def _repin() -> None:
    """Start ``python -m chore_eval.demo`` again with :func:`pinned_kernels` set where they are not
    (the libraries read them once, when they load)."""
    missing = pinned_kernels(cpu_flags(), os.environ)
    if missing:
        print(f"demo: pinning {' '.join(f'{k}={v}' for k, v in missing.items())} (docs/demo.md)", flush=True)
        os.execve(sys.executable, [sys.executable, "-m", "chore_eval.demo", *sys.argv[1:]],
                  {**os.environ, **missing})


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m chore_eval.demo", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--out", type=Path, default=DEFAULT_OUT,
                        help=f"folder for everything the demo writes: data, predictions, scores and its "
                             f"reports in OUT/reports/ (default {DEFAULT_OUT})")
    parser.add_argument("--reference", type=Path, default=REFERENCE,
                        help="the committed reference its tables are compared with (default: the "
                             "repository's reports/)")
    parser.add_argument("--write-reference", action="store_true",
                        help="maintainers (make reference): write the reports into the reference folder "
                             "itself, with the machine they ran on, instead of comparing with it")
    parser.add_argument("--sequences", type=int, default=DEFAULTS["sequences"],
                        help=f"synthetic sequences (default {DEFAULTS['sequences']})")
    parser.add_argument("--frames", type=int, default=DEFAULTS["frames"],
                        help=f"frames per sequence (default {DEFAULTS['frames']})")
    parser.add_argument("--seed", type=int, default=DEFAULTS["seed"],
                        help=f"seed of every stage (default {DEFAULTS['seed']})")
    parser.add_argument("--workers", type=int, default=None, help="processes per stage (default: all cores)")
    args = parser.parse_args(argv)
    reports_root = args.reference if args.write_reference else args.out / "reports"
    if not args.write_reference and _inside(reports_root, args.reference):
        parser.error(f"--out {args.out} puts the reports inside the committed reference {args.reference}; "
                     "regenerate the reference with make reference")
    status = run_demo(args.out, reports_root / "demo", reports_root / "ablation", args.sequences, args.frames,
                      args.seed, args.workers)
    if args.write_reference:
        print(f"demo: reference written to {reports_root}, the machine in "
              f"{reports_root / 'demo' / MACHINE_FILE}")
        return status
    changed = [k for k, v in DEFAULTS.items() if getattr(args, k) != v]
    if changed:
        print(f"\ndemo: not compared with the reference, which is the run with the default "
              f"{', '.join(changed)} ({', '.join(f'{k} {DEFAULTS[k]}' for k in changed)})")
        return status
    if not (args.reference / TOLERANCE_FILE).is_file():
        print(f"\ndemo: not compared with a reference: {args.reference / TOLERANCE_FILE} is missing (the "
              "committed reference exists in a clone of the repository)")
        return status
    return compare_with_reference(reports_root, args.reference) or status


if __name__ == "__main__":
    _repin()
    sys.exit(main())
