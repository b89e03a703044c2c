"""``make demo``: the main job on the embedded synthetic default, end to end, checked against the reference.

1. ``chore-synth``: a small synthetic BEHAVE-format dataset (free body model, all object categories).
2. ``chore-prep --dry-run`` then ``chore-prep``: the inventory and the depth-aware training items.
3. ``chore-eval --ablation``: the CHORE fitter's ablation rows a-g (from the committed checkpoints) and
   the baselines (FrankMocap, PHOSA-style, naive) on the test split (Kinect 1), scored, with the
   ablation table and Tables 1-2 in ``OUT/reports/ablation/``.
4. ``chore-eval run --method chore``: the CHORE fitter with every default, so with its default network
   (``depth-aware-1008``; ablation row g runs the 752-item ``depth-aware.pt`` the other rows' networks
   were trained alike with).
5. ``chore-eval score`` per method (the baselines from the ablation run, CHORE from step 4) and
   ``chore-eval report``: the comparison in ``OUT/reports/demo/``.
6. The comparison of every table with the committed reference (the repository's ``reports/demo/`` and
   ``reports/ablation/``): one verdict per table, identical, within tolerance or beyond it (then the
   largest differences and exit status 3); ``chore_eval.reports.reference_check``.

Everything goes under ``--out`` (default ``work-data/demo/``, git-ignored), never over committed files;
``--write-reference`` (``make reference``, for maintainers) writes the reports into the reference itself
with the machine they ran on. Each stage is a console script's ``main`` (found by its command name in
the toolkit's entry points, so the library does not import the ``preprocessing`` package it runs)
called with its argument list: the demo runs exactly the commands the documentation lists (printed
before each stage). Finished stages are skipped on a re-run. Run as a script it first pins the kernel
choices of :data:`PINNED_KERNELS` (``docs/demo.md``).
"""

from __future__ import annotations

import argparse
import json
import os
import sys
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path

from chore_eval.common.atomic import write_json_atomic
from chore_eval.common.machine import cpu_flags, machine_record
from chore_eval.common.plugins import console_main
from chore_eval.common.stages import command_line
from chore_eval.model.precision import choose_precision
from chore_eval.reports.reference_check import (
    BEYOND,
    IDENTICAL,
    WITHIN,
    ReferenceCheckError,
    compare_reports,
    read_tolerances,
    verdict_lines,
)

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
#: Exit status when a table differs from the reference beyond its tolerance.
EXIT_BEYOND = 3
#: Kernel choices the demo pins, each where the CPU has the instructions it needs (``/proc/cpuinfo``
#: flags), so that its numbers do not follow the code path the library would pick for the CPU:
#: ``variable: (flags needed, value)`` (measured in ``reports/demo/REFERENCE.md``).
PINNED_KERNELS: dict[str, tuple[frozenset[str], str]] = {
    "OPENBLAS_CORETYPE": (frozenset({"avx2", "fma"}), "Haswell"),
}


def command(program: str) -> Callable[[Sequence[str]], int]:
    """The ``main`` of the toolkit's console script ``program`` (e.g. ``chore-prep``)."""
    try:
        return console_main(program)
    except LookupError as exc:
        raise SystemExit(f"demo: {exc}") from None


def _stage(title: str, program: str, argv: list[str], allow: tuple[int, ...] = ()) -> int:
    print(f"\n== {title}\n{command_line(program, argv)}", flush=True)
    status = command(program)(argv)
    if status and status not in allow:
        raise SystemExit(f"demo: stage '{title}' failed with exit status {status}")
    return status


def run_demo(work: Path, reports: Path, ablation_reports: Path, sequences: int, frames: int, seed: int,
             workers: int | None) -> int:
    """Run every stage into ``work``, write the ablation report to ``ablation_reports`` and the
    comparison to ``reports``; 1 when an ablation stage failed (its report says which), else 0."""
    data, prep, ablation, scores = work / "behave", work / "prep", work / "ablation", work / "scores"
    jobs = [] if workers is None else ["--workers", str(workers)]
    if not (data / "split.json").is_file():
        _stage("synthesise a BEHAVE-format dataset", "chore-synth",
               [str(data), "--sequences", str(sequences), "--frames", str(frames), "--seed", str(seed),
                *jobs])
    _stage("validate it", "chore-prep", [str(data), "--dry-run"])
    _stage("preprocess the training items (depth-aware)", "chore-prep",
           [str(data), "-o", str(prep), "--seed", str(seed), *jobs])
    status = _stage("run the ablation rows and the baselines, score them, write the tables", "chore-eval",
                    ["--ablation", str(data), "-o", str(ablation), "--report-dir", str(ablation_reports),
                     "--seed", str(seed), *jobs], allow=(1,))
    _stage("fit CHORE with every default (its default network)", "chore-eval",
           ["run", "--method", "chore", str(data), "-o", str(work / "chore"), "--seed", str(seed), *jobs])
    score_dirs = []
    for method in DEMO_METHODS:
        pred = work / "chore" if method == "chore" else ablation / "pred" / method
        if not (pred / "run.json").is_file():
            print(f"\ndemo: no {method} predictions ({pred}): left out of the comparison", flush=True)
            continue
        protocol = "body-only" if method in HUMAN_ONLY_METHODS else "chore-paper"
        _stage(f"score {method}", "chore-eval",
               ["score", str(pred), "--gt", str(data), "--protocol", protocol, "--method", method,
                "-o", str(scores / method), *jobs])
        score_dirs.append(str(scores / method))
    _stage("combine the reports", "chore-eval", ["report", *score_dirs, "-o", str(reports)])
    record = machine_record()
    record["network_precision"] = choose_precision("auto").describe()
    for folder in (reports, ablation_reports):
        write_json_atomic(folder / MACHINE_FILE, record)
    print(f"\ndemo: reports written to {reports / 'report.md'} and {ablation_reports / 'ablation.md'}")
    return status


def _machine(folder: Path) -> str:
    try:
        record = json.loads((folder / MACHINE_FILE).read_text())
        return f"{record['cpu']} ({', '.join(record['instruction_sets']) or 'no AVX2'})"
    except (OSError, ValueError, KeyError, TypeError):
        return f"a CPU it does not record (no {MACHINE_FILE})"


def compare_with_reference(run_root: Path, reference: Path) -> int:
    """Print one verdict per table of ``run_root`` (holding ``demo/`` and ``ablation/``) against the
    committed ``reference``; :data:`EXIT_BEYOND` when a table differs beyond its tolerance, else 0."""
    tolerance_file = reference / TOLERANCE_FILE
    print(f"\n== compare with the committed reference {reference} (made on {_machine(reference / 'demo')}; "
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
