"""``chore-eval --ablation``: every ablation row and baseline on one dataset, scored with one protocol.

The run is a list of stages. Before it runs, each prints the documented command of the toolkit that
does its work (``$ chore-eval run ...``: the same work by hand). The dataset and retraining stages run
those commands (``chore-synth``, the recipe's); the prediction and scoring stages make the library calls
the commands make (:class:`StageCalls`), in this process; row a scores saved points:

1. ``dataset``: without a dataset, ``chore-synth`` makes the demo-scale synthetic one (reused when there);
2. with ``--retrain``: ``retrain/data`` and ``retrain/<variant>``, the commands of the checkpoints'
   ``recipe.json`` (:mod:`chore_eval.model.reference`) run into ``OUT/training``;
3. per row b–g and per baseline: ``pred/<name>`` (``chore-eval run``:
   :func:`~chore_eval.methods.run_method`) then ``scores/<name>`` (``chore-eval score``:
   :func:`~chore_eval.evaluation.score_folder.score_predictions`); row a: ``scores/a_neural_recon`` from
   row g's saved neural points (Table 2 reads the body-aligned metrics every score folder has);
4. ``report``: ``ablation.md``/``.csv``, ``table1.md``, ``table2.md``, ``orderings.csv``, plots and the
   full comparison ``report.md`` (:mod:`chore_eval.evaluation.ablation`).

**Resume.** ``OUT/state.json`` (written by :class:`~chore_eval.common.stages.StageRunner`) records for
each stage a fingerprint of what it depends on (options, checkpoint digests, the fingerprints, outcomes
and notes of earlier stages) and whether it finished. A finished stage with the same fingerprint whose
output is still there is skipped (the report too, when nothing it is made from changed); an unfinished
one runs again and the methods resume view by view (a view whose prediction files exist is read back); a
prediction stage with failed views runs again to retry them. A prediction stage whose recorded
fingerprint differs is refused (its folder holds outputs of another configuration) unless
``--overwrite`` is given, which removes that folder first; scores and reports are cheap and redone
whenever their inputs changed.

**Failures.** A view that fails is recorded by its method (``pred/<name>/run.json``), collected in
``OUT/failures.csv`` and scored as ``missing``; a stage that fails records its error and the run goes
on; a row whose checkpoint is missing is listed as not run, with the reason, in every table.
"""

from __future__ import annotations

import os
import sys
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import TYPE_CHECKING, Any, TypeVar

import pandas as pd

from chore_eval.ablation import checkpoints as ckpt
from chore_eval.ablation.rows import BASELINES, CHORE_ROW_ARGS, ROWS, BaselineSpec, RowSpec
from chore_eval.common.atomic import write_text_atomic
from chore_eval.common.parallel import ExecutionOptions, default_workers
from chore_eval.common.provenance import file_sha256, write_provenance
from chore_eval.common.stages import (
    CommandRunner,
    Stage,
    StageError,
    StageFailed,
    StageRunner,
    StageSkipped,
    command_line,
    run_command,
    run_console,
    without_options,
)
from chore_eval.evaluation.bootstrap import DEFAULT_RESAMPLES
from chore_eval.evaluation.paper import ABLATION_BY_KEY
from chore_eval.evaluation.scoring import ScoreConfig
from chore_eval.methods import RunOptions, RunResult, parse_method_options, run_method
from chore_eval.metrics import PROTOCOLS, get_protocol
from chore_eval.model.variants import DEPTH_AWARE

if TYPE_CHECKING:
    from chore_eval.evaluation.score_folder import ScoredFolder

_T = TypeVar("_T")

#: The demo-scale synthetic dataset made when no dataset is given (the same as ``make demo``'s).
DEMO_SEQUENCES, DEMO_FRAMES = 8, 3
DEFAULT_DATASET = Path("work-data/demo/behave")
#: Output folder without ``-o``: this when no dataset is given, else ``<BEHAVE_ROOT><OUT_SUFFIX>``.
DEFAULT_OUT = Path("work-data/ablation")
OUT_SUFFIX = "-chore-ablation"
#: Protocols of the main tables: those aligning body and object (Table 2 is always scored body-only).
TABLE_PROTOCOLS = tuple(name for name, protocol in PROTOCOLS.items() if protocol.alignment == "body+object")
PROFILES = ("fast", "fast-paper", "release")

#: Prior seconds per unit of work on one core, replaced by the measured rate once a stage of the kind
#: has run; only used for the overall ETA.
PRIOR_SECONDS = {"synth": 2.5, "items": 1.0, "train": 0.45, "fit:chore:fast": 30.0,
                 "fit:chore:fast-paper": 40.0, "fit:chore:release": 600.0, "fit:phosa": 17.0,
                 "fit:naive": 0.5, "fit:mocap": 0.2, "score": 0.6, "score:neural": 0.3, "report": 8.0}
PARALLEL_KINDS = ("synth", "items", "fit", "score")


class AblationError(StageError):
    """The run cannot go on (bad option, a folder made with another configuration); one line."""


def score_predictions(config: ScoreConfig, output: Path, dataset: str,
                      execution: ExecutionOptions) -> ScoredFolder:
    """:func:`chore_eval.evaluation.score_folder.score_predictions` (imported when first called: it brings
    the plotting libraries, which ``chore-eval``'s parser, reading this module's defaults, does not
    need)."""
    from chore_eval.evaluation import score_folder

    return score_folder.score_predictions(config, output, dataset, execution)


#: Predicts the views of a run: (its options, the method's options record) → its result.
Predict = Callable[[RunOptions, Any], RunResult]
#: Scores a prediction folder: (configuration, score folder, dataset name, execution) → what it did.
Score = Callable[[ScoreConfig, Path, str, ExecutionOptions], "ScoredFolder"]


@dataclass(frozen=True)
class StageCalls:
    """What the stages call (a test records or replaces them): ``predict``, a method over the views
    (:func:`~chore_eval.methods.run_method`, the work of ``chore-eval run``); ``score``, a prediction
    folder into a score folder (:func:`score_predictions`, the work of ``chore-eval score``);
    ``command``, a console command (``chore-synth`` for the default dataset, a recipe's commands;
    :func:`~chore_eval.common.stages.run_console`)."""

    predict: Predict = run_method
    score: Score = score_predictions
    command: CommandRunner = run_console


@dataclass(frozen=True)
class AblationOptions:
    """Everything ``chore-eval --ablation`` was asked for (paths resolved by :func:`resolve_paths`)."""

    behave_root: Path | None = None
    out: Path | None = None
    checkpoints: Path | None = None
    retrain: bool = False
    rows: tuple[str, ...] = tuple(row.key for row in ROWS)
    profile: str = "fast"
    split: str = "test"
    kinect: int = 1
    protocol: str = "chore-paper"
    min_visibility: float = 0.3
    workers: int | None = None
    executor: str = "local"  # where every stage's views and frames run (ExecutionOptions.executor)
    ray_address: str = "auto"
    seed: int = 0
    overwrite: bool = False
    baselines: tuple[str, ...] = tuple(b.name for b in BASELINES)
    report_dir: Path | None = None
    resamples: int = DEFAULT_RESAMPLES
    dataset_folder: Path = DEFAULT_DATASET  # where the demo-scale dataset is made without BEHAVE_ROOT
    fit_args: tuple[str, ...] = ()  # more options of the fitter for every fitted row (`--chore-...`: steps)


    @property
    def execution(self) -> ExecutionOptions:
        """How every stage spreads its views or frames: ``workers`` processes, or tasks on a Ray cluster."""
        return ExecutionOptions(workers=self.workers, executor=self.executor, ray_address=self.ray_address)

    def execution_args(self) -> list[str]:
        """The command-line options of :attr:`execution` (what the printed commands pass on)."""
        args = ["--workers", str(self.workers)] if self.workers else []
        if self.executor != "local":
            args += ["--executor", self.executor, "--ray-address", self.ray_address]
        return args


def resolve_paths(options: AblationOptions) -> AblationOptions:
    """Fill in the default dataset, output and report folders (absolute paths)."""
    root = options.behave_root
    if root is None:
        root = options.dataset_folder
        out = options.out or DEFAULT_OUT
    else:
        from chore_eval.common.paths import default_output

        out = options.out or default_output(root, OUT_SUFFIX)
    out = Path(out).resolve()
    return replace(options, behave_root=Path(root).resolve(), out=out,
                   report_dir=Path(options.report_dir or out / "report").resolve(),
                   checkpoints=None if options.checkpoints is None else Path(options.checkpoints).resolve())


@dataclass
class RunSummary:
    """What the run did: each stage's status and note, the failed views, where the report is."""

    out: Path
    report_dir: Path
    stages: dict[str, dict[str, Any]] = field(default_factory=dict)
    failures: list[dict[str, str]] = field(default_factory=list)

    def main_row_problem(self) -> str:
        """Why the main row (g, the full method) has no scores: "" when it has them or was not asked for."""
        g = ABLATION_BY_KEY["g"].folder
        for name in (f"pred/{g}", f"scores/{g}"):
            stage = self.stages.get(name)
            if stage and stage["status"] in ("failed", "not run"):
                return f"{name} {stage['status']}: {stage['note']}"
        return ""


class AblationRun:
    """Plans and runs the stages of one ablation (see the module docstring): the ``rows`` and
    ``baselines`` that ``options`` selects; ``calls`` are what the stages call (:class:`StageCalls`: by
    default the library's methods runner and scoring, and the console commands)."""

    def __init__(self, options: AblationOptions, rows: Sequence[RowSpec] = ROWS,
                 baselines: Sequence[BaselineSpec] = BASELINES, calls: StageCalls | None = None):
        self.default_dataset = options.behave_root is None
        self.options = resolve_paths(options)
        self.rows = [row for row in rows if row.key in self.options.rows]
        self.baselines = [b for b in baselines if b.name in self.options.baselines]
        self.calls = calls or StageCalls()
        self.out: Path = self.options.out  # type: ignore[assignment]
        self.root: Path = self.options.behave_root  # type: ignore[assignment]
        self.failures: list[dict[str, str]] = []
        self.stage_runner = StageRunner(self.out / "state.json", "ablation",
                                        overwrite=self.options.overwrite, prior_seconds=PRIOR_SECONDS,
                                        parallel_kinds=PARALLEL_KINDS, workers=self.workers,
                                        error=AblationError, on_save=self._save_failures)
        self.status = self.stage_runner.status  # stage name → done | skipped | failed | not run
        self.notes = self.stage_runner.notes
        self.resolved: dict[str, ckpt.Resolved] = {}

    # -- planning --------------------------------------------------------------------------------------

    @property
    def workers(self) -> int:
        return self.options.workers or default_workers()

    def checkpoint_folder(self) -> Path:
        if self.options.retrain:
            return self.out / "training" / "checkpoints"
        return self.options.checkpoints or ckpt.default_folder()

    def views(self) -> int:
        """Views of the split seen by the Kinect (0 before the dataset exists: counted after stage 1)."""
        from chore_eval.behave import BehaveRoot

        if not (self.root / "split.json").is_file() and not (self.root / "sequences").is_dir():
            return DEMO_SEQUENCES * DEMO_FRAMES // 4
        root = BehaveRoot(self.root)
        return sum(len(seq.frames()) for seq in root.sequences()
                   if (self.options.split == "all" or seq.split == self.options.split)
                   and self.options.kinect in seq.kinects)

    def _run_argv(self, method: str, pred: Path, method_args: Sequence[str]) -> list[str]:
        """The ``chore-eval run`` command line (after the program) that does a prediction stage's work:
        ``method`` over the run's views into ``pred``, with the method's options ``method_args``."""
        o = self.options
        args = ["run", "--method", method, str(self.root), "-o", str(pred), "--split", o.split, "--kinect",
                str(o.kinect), "--seed", str(o.seed)]
        return args + o.execution_args() + list(method_args)

    def _run_options(self, method: str, pred: Path) -> RunOptions:
        """What :meth:`_run_argv`'s command is asked to do besides the method's own options: ``method``
        over the split's views of the dataset into ``pred``, the run's seed and workers."""
        o = self.options
        return RunOptions(method=method, gt_root=self.root, output=pred, split=o.split, kinect=o.kinect,
                          seed=o.seed, execution=o.execution)

    def _score_args(self) -> list[str]:
        o = self.options
        args = ["--gt", str(self.root), "--protocol", o.protocol, "--split", o.split, "--kinect",
                str(o.kinect), "--min-visibility", str(o.min_visibility), "--seed", str(o.seed)]
        return args + o.execution_args()

    def _score_config(self, method: str, pred: Path) -> ScoreConfig:
        """What :meth:`_score_args` ask for: the predictions in ``pred``, named ``method``, against the
        dataset, with the run's protocol, split, view and visibility rule (joints and contacts too)."""
        o = self.options
        return ScoreConfig(gt_root=str(self.root), pred_root=str(pred.resolve()), method=method,
                           protocol=get_protocol(o.protocol, o.seed), split=o.split, kinect=o.kinect,
                           min_visibility=o.min_visibility)

    def plan(self) -> list[Stage]:
        stages: list[Stage] = []
        o = self.options
        if self.default_dataset:
            stages.append(self._dataset_stage())
        if o.retrain:
            stages += self._training_stages()
        views = self.views()
        by_key = {row.key: row for row in self.rows}
        order = [by_key[k] for k in ("g", "a", "d", "e", "f", "b", "c") if k in by_key]
        for row in order:
            if row.key == "a":
                stages.append(self._neural_stage(row, views))
                continue
            stages.append(self._row_prediction_stage(row, views))
            pred = f"pred/{row.folder}"
            stages.append(self._score_stage(row.folder, views, pred))
        for baseline in self.baselines:
            stages.append(self._baseline_stage(baseline, views))
            stages.append(self._score_stage(baseline.name, views, f"pred/{baseline.name}"))
        stages.append(Stage("report", "report", 1, self._report_inputs, self._report,
                            self.options.report_dir / "ablation.md"))
        return stages

    def _dataset_stage(self) -> Stage:
        o = self.options
        argv = [str(self.root), "--sequences", str(DEMO_SEQUENCES), "--frames", str(DEMO_FRAMES),
                "--seed", str(o.seed), *o.execution_args()]

        def execute() -> str:
            if (self.root / "split.json").is_file():
                return f"reusing the synthetic dataset in {self.root}"
            run_command(self.calls.command, "chore-synth", argv)
            return f"synthetic dataset written to {self.root}"

        return Stage("dataset", "synth", DEMO_SEQUENCES * DEMO_FRAMES, lambda: {"argv": argv[1:]}, execute,
                     then=lambda: self.plan()[1:])  # the view counts are known now

    def _training_stages(self) -> list[Stage]:
        """The recipe next to the checkpoints (``recipe.json``), run into ``OUT/training``: its data
        commands, then each variant's training and export (to ``OUT/training/checkpoints/``)."""
        from chore_eval.model.reference import (
            data_commands,
            read_recipe,
            run_resumable,
            train_commands,
            training_steps,
        )

        source = self.options.checkpoints or ckpt.default_folder()
        recipe = read_recipe(source / "recipe.json")
        work = self.out / "training"
        needed = {row.checkpoint for row in self.rows if row.checkpoint}
        recorded = recipe.get("checkpoints", {})
        names = {}  # each needed variant's recipe entry, by the names its checkpoint goes by
        for variant in ckpt.ABLATION_VARIANTS:
            entry = next((n for n in ckpt.checkpoint_stems(variant) if n in recorded), None)
            if variant in needed and entry:
                names[variant] = entry
        variants = tuple(names)
        data = data_commands(work, tuple(names.values()), recipe)

        def run(commands: list[list[str]]) -> str:
            return run_resumable(self.calls.command, commands)

        stages = [Stage("retrain/data", "items", self.views() * 4, lambda: {"commands": data},
                        lambda: run(data), work, guarded=True)]
        for variant in variants:
            commands = train_commands(work, names[variant], recipe)

            def inputs(commands: list[list[str]] = commands) -> dict[str, Any]:
                return {"commands": commands, "data": self.stage_runner.recorded_fingerprint("retrain/data")}

            # Not guarded: a training continues with --resume (and chore-train refuses a run of another kind).
            stages.append(Stage(f"retrain/{variant}", "train", training_steps(commands), inputs,
                                lambda commands=commands: run(commands), depends=("retrain/data",)))
        return stages

    def _checkpoint(self, variant: str) -> ckpt.Resolved:
        if variant not in self.resolved:
            self.resolved[variant] = ckpt.resolve(self.checkpoint_folder(), variant)
        return self.resolved[variant]

    def _row_prediction_stage(self, row: RowSpec, views: int) -> Stage:
        pred = self.out / "pred" / row.folder
        depends = (f"retrain/{row.checkpoint}",) if self.options.retrain and row.checkpoint else ()

        def method_args() -> list[str]:
            args = []
            if row.method == "chore":
                args += ["--chore-profile", self.options.profile, *CHORE_ROW_ARGS, *self.options.fit_args]
            if row.checkpoint_option and row.checkpoint:
                args += [row.checkpoint_option, str(self._checkpoint(row.checkpoint).path)]
            return args + list(row.args)

        def inputs() -> dict[str, Any]:
            found = self._checkpoint(row.checkpoint) if row.checkpoint else None
            if found is not None and found.path is None:
                raise StageSkipped(f"{found.reason}; pass --checkpoints DIR or --retrain")
            argv = self._run_argv(row.method, pred, method_args())
            return {"method": row.method, "options": _portable(argv, self.root, pred),
                    "checkpoint": found.digest if found else None, "dataset": str(self.root)}

        def execute() -> str:
            return self._predict(row.method, pred, method_args())

        return Stage(f"pred/{row.folder}", f"fit:{row.method}:{self.options.profile}"
                     if row.method == "chore" else f"fit:{row.method}", views, inputs, execute, pred,
                     depends, guarded=True)

    def _baseline_stage(self, baseline: BaselineSpec, views: int) -> Stage:
        pred = self.out / "pred" / baseline.name
        argv = self._run_argv(baseline.name, pred, baseline.args)
        return Stage(f"pred/{baseline.name}", f"fit:{baseline.name}", views,
                     lambda: {"options": _portable(argv, self.root, pred), "dataset": str(self.root)},
                     lambda: self._predict(baseline.name, pred, baseline.args), pred, guarded=True)

    def _score_stage(self, name: str, views: int, pred_stage: str) -> Stage:
        out = self.out / "scores" / name
        pred = self.out / "pred" / name
        argv = ["score", str(pred), *self._score_args(), "--method", name, "-o", str(out)]

        def execute() -> str:
            print(command_line("chore-eval", argv), flush=True)
            config, execution = self._score_config(name, pred), self.options.execution
            scored = _call(lambda: self.calls.score(config, out, self.root.name, execution))
            if scored.run is None:
                raise StageFailed(f"chore-eval: error: {scored.nothing_selected()}")
            print(scored.summary_line(), flush=True)
            for line in scored.warning_lines():
                print(line, file=sys.stderr, flush=True)
            return "" if scored.scored else "no frame scored"

        return Stage(f"scores/{name}", "score", views,
                     lambda: {"options": _portable(argv, self.root, out),
                              "pred": self.stage_runner.recorded_fingerprint(pred_stage),
                              "predicted": _digest(pred / "run.json")},
                     execute, out, depends=(pred_stage,))

    def _neural_stage(self, row: RowSpec, views: int) -> Stage:
        g_pred = self.out / "pred" / ABLATION_BY_KEY["g"].folder
        out = self.out / "scores" / row.folder
        o = self.options

        def execute() -> str:
            from chore_eval.ablation.neural import score_neural_reconstruction
            from chore_eval.evaluation.report import write_score_dir

            config = replace(self._score_config(row.folder, g_pred), joints=False, contacts=False)
            scores = score_neural_reconstruction(config, execution=o.execution)
            if not scores:
                raise StageFailed("no frames selected")
            run = write_score_dir(out, scores, config, self.root.name)
            frames = run.frames[run.frames["status"] == "scored"]
            if not len(frames):
                first = run.frames["message"].iloc[0]
                return f"no view scored ({first})"
            return (f"neural points per view: {frames['neural_points_human'].mean():.0f} human, "
                    f"{frames['neural_points_object'].mean():.0f} object")

        return Stage(f"scores/{row.folder}", "score:neural", views,
                     lambda: {"protocol": o.protocol, "seed": o.seed, "split": o.split, "kinect": o.kinect,
                              "min_visibility": o.min_visibility,
                              "pred": self.stage_runner.recorded_fingerprint(f"pred/{g_pred.name}"),
                              "predicted": _digest(g_pred / "run.json")},
                     execute, out, depends=(f"pred/{g_pred.name}",))

    # -- execution -------------------------------------------------------------------------------------

    def _predict(self, method: str, pred: Path, method_args: Sequence[str]) -> str:
        """Run ``method`` with its options ``method_args`` over the views into ``pred`` (printing the
        equivalent ``chore-eval run`` command first, and after it what the command prints); its failed
        views are recorded (``failures.csv``; the stage runs again to retry them). Returns the note;
        StageFailed when no view was predicted or the run could not start."""
        print(command_line("chore-eval", self._run_argv(method, pred, method_args)), flush=True)
        run = self._run_options(method, pred)
        result = _call(lambda: self.calls.predict(run, parse_method_options(method, method_args)))
        print(result.summary_line(method, pred), flush=True)
        for line in result.warning_lines(pred):
            print(line, file=sys.stderr, flush=True)
        failures = result.failures
        stage = f"pred/{pred.name}"
        self.failures = [f for f in self.failures if f["stage"] != stage]
        self.failures += [{"stage": stage, **{k: str(v) for k, v in f.items()}} for f in failures]
        self.stage_runner.failed_views[stage] = len(failures)
        first = failures[0]["reason"] if failures else ""
        if not result.written:
            raise StageFailed(f"no view predicted, {len(failures)} failed (first: {first})")
        if failures:
            return f"{result.written} views predicted, {len(failures)} failed (first: {first})"
        return f"{result.written} views predicted"

    def _load_failures(self) -> None:
        """Read ``OUT/failures.csv`` of an earlier run (the failed views of stages skipped now)."""
        failures = self.out / "failures.csv"
        if failures.is_file() and failures.stat().st_size > 1:
            self.failures = pd.read_csv(failures, dtype=str).fillna("").to_dict("records")

    def _save_failures(self) -> None:
        """Write ``OUT/failures.csv`` (after every write of the state file)."""
        table = pd.DataFrame(self.failures, columns=["stage", "sequence", "frame", "kinect", "reason"])
        write_text_atomic(self.out / "failures.csv", table.to_csv(index=False, lineterminator="\n"))

    def run(self) -> RunSummary:
        """Run (or resume) every stage; returns the summary. AblationError for what stops the run."""
        o = self.options
        self.out.mkdir(parents=True, exist_ok=True)
        self.stage_runner.load()
        self._load_failures()
        default = " (the demo-scale synthetic default; reused when there)" if self.default_dataset else ""
        retrained = " (retrained here)" if o.retrain else ""
        print(f"ablation: dataset {self.root}{default}\nablation: output {self.out}; report {o.report_dir}"
              f"\nablation: checkpoints {self.checkpoint_folder()}{retrained}", flush=True)
        stages = self.plan()
        planned = {stage.name for stage in stages}
        self.failures = [f for f in self.failures if f.get("stage") in planned]  # this run's stages only
        self.stage_runner.run(stages)
        write_provenance(self.out, self.record(self.out), {"ablation": o.seed})
        return RunSummary(self.out, o.report_dir, {name: {"status": self.status[name],
                                                          "note": self.notes.get(name, "")}
                                                   for name in self.status}, self.failures)

    def record(self, base: Path) -> dict[str, Any]:
        """The run's configuration for a provenance file in ``base`` (JSON-ready; folders relative to
        ``base``, so a report moved with its inputs or made in another checkout records the same)."""
        o = self.options

        def rel(path: Path) -> str:
            return os.path.relpath(path, base)

        return {"behave_root": rel(self.root), "out": rel(self.out),
                "checkpoints": rel(self.checkpoint_folder()),
                "retrain": o.retrain, "rows": "".join(o.rows), "profile": o.profile, "split": o.split,
                "kinect": o.kinect, "protocol": o.protocol, "min_visibility": o.min_visibility,
                "seed": o.seed, "baseline_methods": list(o.baselines), "bootstrap_resamples": o.resamples,
                "checkpoint_sha256": {v: r.digest for v, r in self.resolved.items() if r.digest},
                "checkpoint_steps": {v: r.steps for v, r in self.resolved.items() if r.steps is not None}}

    # -- report ----------------------------------------------------------------------------------------

    def _row_note(self, row: RowSpec) -> str:
        """Why a row has no scores, or what the reader should know about its scores."""
        stages = [f"scores/{row.folder}"]
        if row.key != "a":
            stages.insert(0, f"pred/{row.folder}")
        for name in stages:
            status = self.status.get(name)
            if status == "not run":
                return f"not run: {self.notes[name]}"
            if status == "failed":
                return f"failed: {self.notes[name]}"
        if row.key == "a":
            return self.notes.get(stages[0], "")
        parts = [self.notes[stages[0]]] if "failed" in self.notes.get(stages[0], "") else []
        if row.checkpoint and row.checkpoint != DEPTH_AWARE and row.checkpoint in self.resolved:
            reference = self.resolved.get(DEPTH_AWARE)
            parts.append(ckpt.training_note(self.resolved[row.checkpoint], reference))
        return "; ".join(p for p in parts if p)

    def _report_inputs(self) -> dict[str, Any]:
        """What the report is made from: each earlier stage's fingerprint, outcome and note, the bootstrap
        settings and the toolkit's version (a finished report with the same inputs is kept)."""
        from chore_eval import __version__

        def outcome(name: str) -> str:
            return "done" if self.status.get(name) in ("done", "skipped") else str(self.status.get(name))

        recorded = self.stage_runner.recorded_fingerprint
        stages = {name: [recorded(name), outcome(name), self.notes.get(name, "")] for name in self.status
                  if name.startswith(("pred/", "scores/"))}
        o = self.options
        return {"stages": stages, "seed": o.seed, "resamples": o.resamples, "profile": o.profile,
                "report_dir": str(o.report_dir), "version": __version__}

    def _report(self) -> str:
        from chore_eval.evaluation.ablation import (
            ReportSettings,
            ablation_entries,
            write_ablation,
            write_orderings,
            write_table1,
            write_table2,
        )
        from chore_eval.evaluation.report import ScoreDirError, load_score_dir, write_comparison

        def load(folder: Path):
            try:
                return load_score_dir(folder)
            except ScoreDirError:
                return None

        o = self.options
        report = o.report_dir
        settings = ReportSettings(seed=o.seed, resamples=o.resamples)
        rows = {row.folder: load(self.out / "scores" / row.folder) for row in self.rows}
        notes = {row.folder: self._row_note(row) for row in self.rows}
        for folder, run in rows.items():
            if run is None and not notes[folder]:
                notes[folder] = "not run"
        profile = f" Fitter profile `{o.profile}`."
        definitions = {row.key: row.definition + ("." if row.key == "a" else "." + profile)
                       for row in self.rows}
        tables = [write_ablation(report, ablation_entries(rows, notes), settings, definitions)]
        g = rows.get(ABLATION_BY_KEY["g"].folder)
        main = {"chore": g, **{b.name: load(self.out / "scores" / b.name) for b in self.baselines
                               if "table1" in b.tables}}
        tables.append(write_table1(report, main, settings, self._method_notes(main)))
        human = {b.name: load(self.out / "scores" / b.name) for b in self.baselines if "table2" in b.tables}
        human["chore"] = g
        human = {name: human[name] for name in ("mocap", "phosa", "chore") if name in human}
        tables.append(write_table2(report, human, settings, self._method_notes(human)))
        write_orderings(report, tables)
        runs = [run for run in rows.values() if run is not None]
        runs += [load(self.out / "scores" / b.name) for b in self.baselines]
        runs = [run for run in runs if run is not None]
        if runs:
            write_comparison(report, [_named(r) for r in runs], {**self.record(report), "ablation": True},
                             ablation=True)
        write_provenance(report, self.record(report), {"bootstrap": o.seed})
        return f"report written to {report}"

    def _method_notes(self, runs: dict[str, Any]) -> dict[str, str]:
        notes = {}
        for name, run in runs.items():
            stage = f"pred/{ABLATION_BY_KEY['g'].folder if name == 'chore' else name}"
            if run is None:
                status = self.status.get(stage, "not run")
                notes[name] = f"{status}: {self.notes.get(stage, '')}".rstrip(": ")
            elif name == "mocap":
                notes[name] = ("simulated: the synthetic dataset draws each view's FrankMocap error "
                               "(6–8 cm v2v) by construction, so this row measures the simulator")
        return notes


def _named(run):
    return replace(run, label=run.method)


def _call(work: Callable[[], _T]) -> _T:
    """``work()``, a stage's library call; what would end its command with an error (bad input, a file
    that cannot be read, or a bug) is StageFailed with that command's error line, and the run goes on."""
    try:
        return work()
    except (ValueError, OSError) as exc:
        raise StageFailed(f"chore-eval: error: {exc}") from exc
    except Exception as exc:  # a bug in a stage must not end the whole run
        raise StageFailed(f"chore-eval: error: {type(exc).__name__}: {exc}") from exc


def _digest(path: Path) -> str | None:
    """SHA-256 of a small file (a prediction folder's run.json), None when it is not there."""
    return file_sha256(path)[:16] if path.is_file() else None


def _portable(argv: Sequence[str], root: Path, out: Path) -> list[str]:
    """``argv`` without what does not change results (paths of the dataset and output, where and on how
    many workers it runs)."""
    return [token for token in without_options(argv)
            if token not in (str(root), str(out)) and not token.endswith(".pt")]


def run_ablation(options: AblationOptions, **kwargs: Any) -> RunSummary:
    """Run (or resume) the ablation described by ``options`` (see the module docstring)."""
    return AblationRun(options, **kwargs).run()
