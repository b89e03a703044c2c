"""``chore-eval``: score predictions against BEHAVE-format ground truth, combine reports, run methods.

    chore-eval score PRED_ROOT --gt BEHAVE_ROOT [--protocol chore-paper|rhobin|body-only] -o REPORT_DIR
    chore-eval report SCORE_DIR [SCORE_DIR ...] [--ablation] -o DIR
    chore-eval run --method mocap BEHAVE_ROOT -o PRED_ROOT [--split test] [--kinect 1]
    chore-eval --ablation [BEHAVE_ROOT] [-o OUT] [--rows abcdefg] ...   (the same as: chore-eval ablation)
    chore-eval render PRED_ROOT [--gt BEHAVE_ROOT] -o DIR
    chore-eval export-demo-layout BEHAVE_ROOT -o DIR [--split test] [--kinect 1] [--scale F]

Bad input ends with a one-line error and exit status 2.
"""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

from chore_eval.behave import BehaveFormatError, BehaveRoot, NotBehaveRootError
from chore_eval.behave.demo_layout import DEMO_KINECT, PhotoSet, parse_intrinsics
from chore_eval.common.parallel import add_execution_arguments, execution_from_args
from chore_eval.common.plugins import EXIT_NOTHING_DONE
from chore_eval.common.safe_pickle import PickleReadError, UnsafePickleError
from chore_eval.methods import RunOptions, available_methods, run_method
from chore_eval.methods.registry import add_method_arguments, method_options
from chore_eval.metrics import PROTOCOLS, get_protocol

EXIT_BAD_INPUT = 2


class UsageError(ValueError):
    """Bad command-line input: printed as one line, exit status 2."""


# ---- score ---------------------------------------------------------------------------------------------

def cmd_score(args: argparse.Namespace) -> int:
    from chore_eval.evaluation.score_folder import (
        load_symmetries,
        read_prediction_input,
        recorded_method,
        score_predictions,
    )
    from chore_eval.evaluation.scoring import ScoreConfig

    execution = execution_from_args(args)  # first: a missing Ray is one line, before anything is read
    root = BehaveRoot(args.gt)
    rhobin = read_prediction_input(args.pred_root, args.format, args.kinect)
    config = ScoreConfig(
        gt_root=str(root.path), pred_root=str(Path(args.pred_root).resolve()),
        method=args.method or recorded_method(args.pred_root),
        protocol=get_protocol(args.protocol, args.seed), prediction_format=args.format, split=args.split,
        kinect=args.kinect,
        min_visibility=args.min_visibility, keep_unknown_visibility=args.keep_unknown_visibility,
        categories=[c for c in args.categories.split(",") if c] if args.categories else None,
        joints=not args.no_joints, contacts=not args.no_contacts, body_model_dir=args.model_dir,
        symmetries=load_symmetries(args.symmetries),
    )
    scored = score_predictions(config, args.output, args.dataset_name or root.path.name, execution, rhobin)
    note = scored.selection_note()
    if note:
        print(note, file=sys.stderr)
    if scored.run is None:
        raise UsageError(scored.nothing_selected())
    print(scored.summary_line())
    for line in scored.warning_lines():
        print(line, file=sys.stderr)
    if not scored.scored:
        print(f"chore-eval: error: {scored.nothing_scored()}", file=sys.stderr)
        return EXIT_NOTHING_DONE
    return 0


# ---- report --------------------------------------------------------------------------------------------

def cmd_report(args: argparse.Namespace) -> int:
    from chore_eval.evaluation.report import ScoreDirError, load_score_dir, write_comparison

    runs = []
    for folder in args.score_dirs:
        try:
            run = load_score_dir(folder)
        except ScoreDirError as exc:
            raise UsageError(str(exc)) from None
        if args.ablation:
            run.label = Path(folder).resolve().name
        runs.append(run)
    # Relative to the report folder, so a report moved with its inputs (or made in another checkout)
    # records the same provenance.
    out = Path(args.output).resolve()
    score_dirs = [os.path.relpath(Path(f).resolve(), out) for f in args.score_dirs]
    config = {"score_dirs": score_dirs, "ablation": args.ablation, "gallery": not args.no_gallery}
    if args.ablation:
        from chore_eval.evaluation.ablation import (
            ReportSettings,
            ablation_entries,
            reference_entry,
            settings_record,
            write_ablation,
        )

        entries = ablation_entries({run.label: run for run in runs})
        try:
            reference = reference_entry({e.name for e in entries}, args.reference)
        except ValueError:
            raise UsageError(f"--reference {args.reference}: not one of the score folders "
                             f"({', '.join(run.label for run in runs)})") from None
        if reference is None:
            print("note: no row g among the score folders (name one g_full, or pass --reference FOLDER): "
                  "ablation.md and the differences are not written", file=sys.stderr)
        else:
            settings = ReportSettings(seed=args.seed)
            config.update(settings_record(settings), reference=reference)
            write_ablation(args.output, entries, settings, reference=reference)
    path = write_comparison(args.output, runs, config, ablation=args.ablation, gallery=not args.no_gallery,
                            execution=execution_from_args(args))
    written = args.ablation and (Path(args.output) / "ablation.md").is_file()
    print(f"{len(runs)} score folders combined → {path}"
          + (f" and {Path(args.output) / 'ablation.md'}" if written else ""))
    return 0


# ---- run -----------------------------------------------------------------------------------------------

def _photo_set(args: argparse.Namespace) -> PhotoSet | None:
    """The photos of ``--images`` (None without it); UsageError for a combination that makes no sense."""
    photo_only = [flag for flag, value in (("--object", args.object), ("--templates", args.templates),
                                           ("--intrinsics", args.intrinsics)) if value is not None]
    if args.images is None:
        if args.gt_root is None:
            raise UsageError("give a BEHAVE_ROOT or --images DIR (photos in CHORE's demo layout)")
        if photo_only:
            raise UsageError(f"{', '.join(photo_only)} go with --images DIR (photos), not with a BEHAVE_ROOT")
        return None
    if args.gt_root is not None:
        raise UsageError(f"give either a BEHAVE_ROOT ({args.gt_root}) or --images DIR, not both")
    if not args.object:
        raise UsageError("--images needs --object NAME (the object category the photos show)")
    if args.kinect != DEMO_KINECT:
        raise UsageError(f"--kinect {args.kinect}: photos in CHORE's demo layout are view {DEMO_KINECT}")
    try:
        intrinsics = None if args.intrinsics is None else parse_intrinsics(args.intrinsics)
    except ValueError as exc:
        raise UsageError(str(exc)) from None
    return PhotoSet(images=Path(args.images).expanduser().resolve(), category=args.object,
                    templates=None if args.templates is None else Path(args.templates).expanduser().resolve(),
                    intrinsics=intrinsics, gender=args.gender)


def run_options(args: argparse.Namespace) -> RunOptions:
    """The typed options of ``chore-eval run`` from its parsed arguments (built once, here)."""
    photos = _photo_set(args)
    return RunOptions(method=args.method, gt_root=None if photos else Path(args.gt_root),
                      output=Path(args.output), split=args.split, kinect=args.kinect, seed=args.seed,
                      execution=execution_from_args(args), photos=photos, overwrite=args.overwrite)


def cmd_run(args: argparse.Namespace) -> int:
    run = run_options(args)
    result = run_method(run, method_options(run.method, args))
    print(result.summary_line(run.method, args.output))
    for line in result.warning_lines(run.output):
        print(line, file=sys.stderr)
    if not result.written:
        print(f"chore-eval: error: no view was predicted ({len(result.failures)} failed)", file=sys.stderr)
        return EXIT_NOTHING_DONE
    if run.photos is not None and not args.no_render:
        from chore_eval.render.prediction_folder import render_folder

        drawn = render_folder(run.output, run.output, seed=run.seed, execution=run.execution)
        print(f"{len(drawn.rendered)} views drawn (overlay, side view, scene.glb) → {args.output}")
        if drawn.failures:
            print(f"warning: first drawing failure {drawn.failures[0]['view']}: "
                  f"{drawn.failures[0]['reason']}", file=sys.stderr)
    return 0


# ---- ablation ------------------------------------------------------------------------------------------

def cmd_ablation(args: argparse.Namespace) -> int:
    from chore_eval.ablation.rows import parse_rows
    from chore_eval.ablation.runner import AblationOptions, run_ablation

    try:
        rows = parse_rows(args.rows)
    except ValueError as exc:
        raise UsageError(str(exc)) from None
    if args.behave_root is not None and not Path(args.behave_root).is_dir():
        raise UsageError(f"{args.behave_root}: no such folder")
    try:
        execution = execution_from_args(args)
    except ValueError as exc:
        raise UsageError(str(exc)) from None
    options = AblationOptions(
        behave_root=None if args.behave_root is None else Path(args.behave_root),
        out=None if args.output is None else Path(args.output),
        checkpoints=None if args.checkpoints is None else Path(args.checkpoints),
        retrain=args.retrain, rows=rows, profile=args.profile, split=args.split, kinect=args.kinect,
        protocol=args.protocol, min_visibility=args.min_visibility, workers=execution.workers,
        executor=execution.executor, ray_address=execution.ray_address, seed=args.seed,
        overwrite=args.overwrite, resamples=args.resamples,
        report_dir=None if args.report_dir is None else Path(args.report_dir))
    if options.checkpoints is not None and not options.checkpoints.is_dir():
        raise UsageError(f"--checkpoints {options.checkpoints}: no such folder")
    summary = run_ablation(options)
    failed = [name for name, s in summary.stages.items() if s["status"] == "failed"]
    not_run = [name for name, s in summary.stages.items() if s["status"] == "not run"]
    print(f"\nablation: report in {summary.report_dir} (ablation.md, table1.md, table2.md); "
          f"{len(summary.failures)} views failed (failures.csv), {len(failed)} stages failed, "
          f"{len(not_run)} not run")
    orderings = summary.report_dir / "orderings.csv"
    if orderings.is_file() and orderings.stat().st_size > 1:
        import pandas as pd

        verdicts = pd.read_csv(orderings)["verdict"].str.split(" ").str[0].value_counts()
        print("ablation: the paper's orderings here: " + ", ".join(f"{n} {v}" for v, n in verdicts.items()))
    for name in failed + not_run:
        print(f"warning: {name}: {summary.stages[name]['note']}", file=sys.stderr)
    main_row = summary.main_row_problem()
    if main_row:
        print(f"chore-eval: error: the main row (g) has no scores: {main_row}", file=sys.stderr)
    return EXIT_NOTHING_DONE if failed or main_row else 0


def _add_ablation_arguments(parser: argparse.ArgumentParser) -> None:
    from chore_eval.ablation.runner import DEFAULT_DATASET, DEFAULT_OUT, OUT_SUFFIX, PROFILES, TABLE_PROTOCOLS
    from chore_eval.evaluation.bootstrap import DEFAULT_RESAMPLES

    parser.add_argument("behave_root", nargs="?", default=None, metavar="BEHAVE_ROOT",
                        help="BEHAVE-format dataset (default: the demo-scale synthetic dataset in "
                             f"{DEFAULT_DATASET}, made by chore-synth when it is not there)")
    parser.add_argument("-o", "--output", default=None, metavar="OUT",
                        help=f"folder for predictions, scores, state and report (default: {DEFAULT_OUT} "
                             f"without BEHAVE_ROOT, else BEHAVE_ROOT{OUT_SUFFIX} beside the dataset, or in "
                             "the working directory when that is not writable; printed)")
    parser.add_argument("--report-dir", default=None, metavar="DIR",
                        help="folder for the tables and plots (default OUT/report)")
    parser.add_argument("--checkpoints", default=None, metavar="DIR",
                        help="folder with depth-aware.pt, weak-perspective.pt, direct-perspective.pt (or "
                             "chore-train run folders of those names); default: the committed reference "
                             "checkpoints. A missing variant makes its row say so")
    parser.add_argument("--retrain", action="store_true",
                        help="WARNING: RUNS THE COMMANDS OF A FILE. First train the checkpoints the rows "
                             "need by running the commands of recipe.json in the checkpoint folder (the "
                             "committed one, or --checkpoints DIR: a folder someone sent you runs its "
                             "recipe), into OUT/training, and use those. Each command is printed before "
                             "it runs; a recipe with any command other than the toolkit's own "
                             "(chore-synth, chore-prep, chore-train, chore-eval, chore-body, python -m "
                             "their modules or chore_eval.model.reference) is refused before anything runs")
    parser.add_argument("--rows", default="abcdefg",
                        help="ablation rows to run, any of abcdefg (g, the reference, always runs); "
                             "default abcdefg")
    parser.add_argument("--profile", choices=PROFILES, default="fast",
                        help="fitter profile of rows b-g (default fast)")
    parser.add_argument("--split", choices=("test", "train", "all"), default="test",
                        help="sequences to run and score, from split.json (default test)")
    parser.add_argument("--kinect", type=int, default=1, help="view to fit and score (default 1)")
    parser.add_argument("--protocol", choices=TABLE_PROTOCOLS, default="chore-paper",
                        help="protocol of the ablation table and Table 1 (Table 2 is always body-only); "
                             "default chore-paper")
    parser.add_argument("--min-visibility", type=float, default=0.3,
                        help="frames scored: visible/full object pixels at least this (default 0.3)")
    add_execution_arguments(parser, task="view",
                            note="every stage (the dataset, the fits, the scoring) is spread so; the "
                                 "tables are the same with any of these settings")
    parser.add_argument("--seed", type=int, default=0,
                        help="seed of the dataset, the fits, the surface samples and the bootstrap "
                             "(default 0)")
    parser.add_argument("--overwrite", action="store_true",
                        help="redo stages whose recorded configuration differs (their folders are "
                             "removed first); without it such a stage is refused")
    parser.add_argument("--resamples", type=int, default=DEFAULT_RESAMPLES,
                        help=f"bootstrap resamples per interval (default {DEFAULT_RESAMPLES})")


# ---- render, export-demo-layout ------------------------------------------------------------------------

def cmd_render(args: argparse.Namespace) -> int:
    from chore_eval.render.prediction_folder import RenderInputError, render_folder

    try:
        result = render_folder(args.pred_root, args.output, gt_root=args.gt, seed=args.seed,
                               max_side=args.max_side or None, execution=execution_from_args(args))
    except RenderInputError as exc:
        raise UsageError(str(exc)) from None
    print(f"{len(result.rendered)} views drawn, {len(result.failures)} failed → {args.output}")
    if result.failures:
        first = result.failures[0]
        print(f"warning: first failure {first['view']}: {first['reason']}", file=sys.stderr)
    return 0


def cmd_export_demo_layout(args: argparse.Namespace) -> int:
    from chore_eval.behave.demo_export import export_demo_layout

    if args.scale <= 0:
        raise UsageError(f"--scale {args.scale}: must be positive")
    if args.person_margin is not None and args.person_margin < 0:
        raise UsageError(f"--person-margin {args.person_margin}: must be 0 or more")
    result = export_demo_layout(args.gt_root, args.output, split=args.split, kinect=args.kinect,
                                scale=args.scale, person_margin=args.person_margin)
    print(f"{len(result.written)} image folders written, {len(result.failures)} views skipped "
          f"→ {args.output}")
    if result.failures:
        first = result.failures[0]
        print(f"warning: first skipped {first['sequence']}/{first['frame']}: {first['reason']}",
              file=sys.stderr)
    return 0


# ---- parser --------------------------------------------------------------------------------------------

def _add_score_parser(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    """Add ``chore-eval score`` (predictions against a ground truth) to ``sub``."""
    score = sub.add_parser("score", help="score predictions against a BEHAVE-format ground truth",
                           description="Score predictions frame by frame and write CSV, markdown and plots.")
    score.add_argument("pred_root", metavar="PRED_ROOT",
                       help="prediction folder (<sequence>/<frame>/k<view>.person|object.pkl/.ply), or a "
                            "results.pkl (or its folder) with --format rhobin")
    score.add_argument("--gt", required=True, metavar="BEHAVE_ROOT", help="BEHAVE-format ground-truth root")
    score.add_argument("-o", "--output", required=True, metavar="REPORT_DIR", help="folder for the report")
    score.add_argument("--protocol", choices=sorted(PROTOCOLS), default="chore-paper",
                       help="chore-paper: Procrustes on body+object, 10000 samples, cm; rhobin: 6000 "
                            "samples, mm; body-only: Procrustes on the body only, cm (default chore-paper)")
    score.add_argument("--format", choices=("layout", "rhobin"), default="layout",
                       help="layout: the per-frame prediction folder; rhobin: a challenge results.pkl")
    score.add_argument("--split", choices=("test", "train", "all"), default="test",
                       help="sequences to score, from split.json (default test)")
    score.add_argument("--kinect", type=int, default=1, help="view to score (default 1, as in the paper)")
    score.add_argument("--min-visibility", type=float, default=0.3,
                       help="keep frames whose visible/full object pixel ratio is at least this "
                            "(default 0.3; 0 keeps every frame). Under --protocol rhobin the excluded "
                            "frames are still scored for the challenge's human track")
    score.add_argument("--keep-unknown-visibility", action="store_true",
                       help="score frames without k<view>.obj_rend_full (visibility unknown); by default "
                            "they are dropped, as CHORE does, and listed in the report")
    score.add_argument("--categories", default=None,
                       help="comma-separated object categories to keep (e.g. a BEHAVE⁻⁻ subset)")
    score.add_argument("--method", default=None,
                       help="method name in the report (default: run.json's method, else the folder name)")
    score.add_argument("--dataset-name", default=None, help="dataset name in the report (default: root name)")
    score.add_argument("--no-joints", action="store_true",
                       help="skip the joint metrics (no body model is loaded for GT joints)")
    score.add_argument("--no-contacts", action="store_true", help="skip the contact metrics")
    score.add_argument("--model-dir", default=None,
                       help="folder with the user's SMPL-H model files (GT fits with 6890 vertices)")
    score.add_argument("--symmetries", default=None,
                       help='JSON {"category": [{"R": [9], "t": [3]}]} of object symmetries for MSSD/MSPD/RE')
    score.add_argument("--seed", type=int, default=0, help="seed of the surface samples (default 0)")
    add_execution_arguments(score, task="frame")
    score.set_defaults(func=cmd_score)


def _add_report_parser(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    """Add ``chore-eval report`` (score folders into one comparison) to ``sub``."""
    report = sub.add_parser("report", help="combine several score folders into one comparison",
                            description="Combine score folders into one comparison report.")
    report.add_argument("score_dirs", nargs="+", metavar="SCORE_DIR",
                        help="folders written by chore-eval score")
    report.add_argument("-o", "--output", required=True, metavar="DIR", help="folder for the comparison")
    report.add_argument("--ablation", action="store_true",
                        help="combine the ablation score dirs into the paper's ablation table (each "
                             "SCORE_DIR is named by its variant; the folder name labels the row) and write "
                             "ablation.md/.csv, the paired bootstrap differences to the reference row and "
                             "their plots")
    report.add_argument("--reference", default=None, metavar="FOLDER",
                        help="with --ablation: the row the differences are taken to (default: the folder "
                             "named g_full or g_...; a folder a_... to g_... stands for the paper's row)")
    report.add_argument("--seed", type=int, default=0,
                        help="with --ablation: seed of the bootstrap resamples (default 0)")
    report.add_argument("--no-gallery", action="store_true",
                        help="leave out the gallery (per method the best, median and worst frames by object "
                             "Chamfer, drawn over the input image and from the side beside the GT; it needs "
                             "the predictions and the dataset the score folders name)")
    add_execution_arguments(report)
    report.set_defaults(func=cmd_report)


def _add_photo_arguments(parser: argparse.ArgumentParser) -> None:
    """The options of ``chore-eval run`` for photos in CHORE's demo layout (``--images DIR`` and the rest)."""
    photos = parser.add_argument_group(
        "photos outside a BEHAVE tree",
        "DIR holds one folder per photo in CHORE's demo layout (k1.color.jpg of any size, "
        "k1.person_mask.jpg, k1.obj_mask.jpg, k1.color.json with OpenPose BODY_25, k1.mocap.json with "
        "FrankMocap's pose and "
        "betas, optional k1.mocap.ply); predictions go to PRED_ROOT/<photo>/ with the photo's camera in "
        "k1.camera.json, then the overlays, side views and scene.glb are drawn there. A folder with a bad "
        "file is recorded in run.json and the others go on.")
    photos.add_argument("--images", default=None, metavar="DIR", help="the photos (instead of BEHAVE_ROOT)")
    photos.add_argument("--object", default=None, metavar="NAME",
                        help="object category of the photos (one of the 20 BEHAVE objects, or a folder "
                             "name under --templates)")
    photos.add_argument("--templates", default=None, metavar="DIR",
                        help="object templates in BEHAVE's objects/ layout (DIR/<name>/<name>_f1000.ply; a "
                             "BEHAVE download's objects/ or its root); default: the toolkit's procedural "
                             "template of the category")
    photos.add_argument("--intrinsics", default=None, metavar="FX,FY,CX,CY",
                        help="the photos' camera in their pixels; default: CHORE's rule (the photo "
                             "brought to BEHAVE's 2048x1536 colour space by its longer side, the crop centre "
                             "moved to the training set's mean, Kinect 1's colour intrinsics)")
    photos.add_argument("--gender", choices=("neutral", "male", "female"), default="neutral",
                        help="gender of the body model for the photos (default neutral; official SMPL-H "
                             "files have no neutral model)")
    photos.add_argument("--no-render", action="store_true",
                        help="do not draw the pictures after the run (chore-eval render PRED_ROOT draws "
                             "them)")


def _add_run_parser(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    """Add ``chore-eval run`` to ``sub``, with the options of every registered method and of photos."""
    methods = available_methods()
    run = sub.add_parser("run", help="run a method over a dataset and write its predictions",
                         description="Run a registered method on every view of a split. Methods: "
                                     + "; ".join(f"{n}: {m.help}" for n, m in sorted(methods.items())))
    run.add_argument("gt_root", metavar="BEHAVE_ROOT", nargs="?", default=None,
                     help="BEHAVE-format dataset root (or --images DIR)")
    run.add_argument("--method", required=True, choices=sorted(methods), help="method to run")
    run.add_argument("-o", "--output", required=True, metavar="PRED_ROOT", help="folder for the predictions")
    run.add_argument("--split", choices=("test", "train", "all"), default="test",
                     help="sequences to run on, from split.json (default test)")
    run.add_argument("--kinect", type=int, default=1, help="view to predict (default 1)")
    run.add_argument("--seed", type=int, default=0, help="seed handed to the method (default 0)")
    run.add_argument("--overwrite", action="store_true",
                     help="PRED_ROOT holds predictions of another run (other method, dataset, view, seed or "
                          "method options, as its run.json says): compute every view again, removing each "
                          "view's earlier files (default: refuse; the same settings resume, keeping "
                          "finished views)")
    add_execution_arguments(run, task="view")
    _add_photo_arguments(run)
    add_method_arguments(run, methods)
    run.set_defaults(func=cmd_run)


def _add_ablation_parser(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    """Add ``chore-eval ablation`` (also spelt ``chore-eval --ablation``) to ``sub``."""
    ablation = sub.add_parser(
        "ablation", help="the paper's ablation (rows a-g), Table 1 and Table 2 end to end "
                         "(also: chore-eval --ablation)",
        description="Run every ablation row (a neural reconstruction only, b weak perspective, c direct "
                    "perspective, d without rotation init, e without translation init, f without contact, "
                    "g full) and the baselines (PHOSA-style, naive, FrankMocap) on the same views, score "
                    "them with one protocol and write ablation.md/.csv, table1.md, table2.md, "
                    "orderings.csv and plots, with paired bootstrap 95 % intervals of every difference to "
                    "row g. Resumable: a re-run skips finished stages. 'chore-eval --ablation ...' is the "
                    "same command.")
    _add_ablation_arguments(ablation)
    ablation.set_defaults(func=cmd_ablation)


def _add_render_parser(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    """Add ``chore-eval render`` (pictures of the predictions) to ``sub``."""
    from chore_eval.render.prediction_folder import DEFAULT_MAX_SIDE

    render = sub.add_parser(
        "render", help="draw every prediction: overlay on the input image, side view, glTF scene",
        description="Per view: the reconstruction over the input image (human and object in two colours, "
                    "contact points marked), a side view (turned 90° about the vertical axis through the "
                    "scene centre) and a scene.glb; with --gt the ground truth beside it in the same views. "
                    "Ray cast on the CPU (Open3D), no OpenGL.")
    render.add_argument("pred_root", metavar="PRED_ROOT", help="prediction folder written by chore-eval run")
    render.add_argument("--gt", default=None, metavar="BEHAVE_ROOT",
                        help="BEHAVE-format root: draw its ground truth beside the prediction (its images "
                             "are the inputs; default: the dataset named in PRED_ROOT/run.json, no GT)")
    render.add_argument("-o", "--output", required=True, metavar="DIR",
                        help="folder for the pictures (same sub-folders as PRED_ROOT; may be PRED_ROOT)")
    render.add_argument("--max-side", type=int, default=DEFAULT_MAX_SIDE,
                        help=f"longer side of the pictures in pixels; larger inputs are shrunk (default "
                             f"{DEFAULT_MAX_SIDE}; 0 = the input's size)")
    render.add_argument("--seed", type=int, default=0, help="seed of the contact point samples (default 0)")
    add_execution_arguments(render, task="view")
    render.set_defaults(func=cmd_render)


def _add_export_demo_layout_parser(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    """Add ``chore-eval export-demo-layout`` (BEHAVE views as demo-layout photos) to ``sub``."""
    export = sub.add_parser(
        "export-demo-layout", help="write BEHAVE views as photos in CHORE's demo layout",
        description="Write each frame of a split, seen by one Kinect, as OUT/<sequence>_<frame>/k1.* in "
                    "CHORE's demo layout (colour, person mask, visible object mask as k1.obj_mask, OpenPose, "
                    "FrankMocap json and ply), with OUT/export.json naming each folder's source view and the "
                    "exact intrinsics of its pixels. Without --scale or --person-margin the files are "
                    "copied byte for byte.")
    export.add_argument("gt_root", metavar="BEHAVE_ROOT", help="BEHAVE-format dataset root")
    export.add_argument("-o", "--output", required=True, metavar="DIR", help="folder for the image folders")
    export.add_argument("--split", choices=("test", "train", "all"), default="test",
                        help="sequences to export, from split.json (default test)")
    export.add_argument("--kinect", type=int, default=1, help="view to export (default 1)")
    export.add_argument("--scale", type=float, default=1.0,
                        help="resample every image by this factor (default 1: copy the files)")
    export.add_argument("--person-margin", type=float, default=None, metavar="FRACTION",
                        help="crop each image to the box of the person and object masks grown by this "
                             "fraction of its size on each side (images of other sizes and shapes)")
    export.set_defaults(func=cmd_export_demo_layout)


def build_parser() -> argparse.ArgumentParser:
    """The parser of ``chore-eval`` and its subcommands (also read by the docs' command pages)."""
    parser = argparse.ArgumentParser(prog="chore-eval", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = parser.add_subparsers(dest="command", required=True)
    for add_subcommand in (_add_score_parser, _add_report_parser, _add_run_parser, _add_ablation_parser,
                           _add_render_parser, _add_export_demo_layout_parser):
        add_subcommand(sub)
    return parser


def _ablation_flag(argv: list[str]) -> list[str]:
    """``chore-eval --ablation ...`` → ``chore-eval ablation ...`` (``report --ablation`` is left alone)."""
    if "--ablation" in argv and (not argv or argv[0] not in ("score", "report", "run", "ablation")):
        return ["ablation", *(a for a in argv if a != "--ablation")]
    return argv


def _is_dataset(root: str, what: str) -> bool:
    """Whether ``root`` is what it is named as (a BEHAVE root, a folder of photos); a path that is not is
    refused later by the command, with its own message."""
    if "photo" in what:
        return any(Path(root).glob(f"*/k{DEMO_KINECT}.color.*"))
    try:
        BehaveRoot(root)
    except NotBehaveRootError:
        return False
    return True


def _check_outputs(args: argparse.Namespace) -> None:
    """Every output folder of the command writable and none inside the dataset it reads
    (OutputFolderError)."""
    from chore_eval.common.paths import check_output_folder, check_outside

    for flag, folder in (("-o", getattr(args, "output", None)),
                         ("--report-dir", getattr(args, "report_dir", None))):
        if folder is None:
            continue
        check_output_folder(folder, flag)
        for root, what in ((getattr(args, "gt_root", None), "the BEHAVE root"),
                           (getattr(args, "gt", None), "the BEHAVE root (--gt)"),
                           (getattr(args, "behave_root", None), "the BEHAVE root"),
                           (getattr(args, "images", None), "the photo folder (--images)")):
            if root is not None and _is_dataset(root, what):
                check_outside(folder, root, flag, what)


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(_ablation_flag(list(sys.argv[1:] if argv is None else argv)))
    try:
        _check_outputs(args)
        return args.func(args)
    except BehaveFormatError as exc:
        print(f"chore-eval: error: {exc}", file=sys.stderr)
    except (UsageError, NotBehaveRootError, UnsafePickleError, PickleReadError, ValueError, OSError) as exc:
        print(f"chore-eval: error: {exc}", file=sys.stderr)
    return EXIT_BAD_INPUT


if __name__ == "__main__":
    sys.exit(main())
