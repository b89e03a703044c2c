"""The CHORE fitter on exact (oracle) fields, one test view per category (``--split train``: one train
view): does the optimiser recover the GT from the FrankMocap-style start? (issue 15: SMPL Chamfer
<= 2.5 cm, object <= 3 cm, combined Procrustes, on every synthetic category).

Per view: ``chore_eval.fitting.oracle.oracle_view`` (exact UDFs, parts, centres and rotation target from
the GT meshes, moved into the depth-aware virtual frame pixel-exactly), the view's own masks, OpenPose and
simulated FrankMocap as the start, the profile's schedule; scored with the toolkit's ``chore-paper``
metrics against the GT in the real camera frame. Writes ``oracle_<profile>.csv`` (one row per view:
start and fit Chamfer, v2v, rotation and centre errors, steps, seconds) and ``oracle_<profile>.md``
beside this script (or in ``--out``), both rewritten after every finished view; a second run keeps the
views already in the CSV and fits only the others (``--overwrite`` starts afresh). The fits depend
on torch's thread count (the reduction order moves H3's plateau stop): ``--workers 2`` (one thread per
pool worker) reproduces the committed files; ``--workers 1`` runs in this process with torch's default
threads and differs slightly (boxtiny: 210 against 250 H3 steps, object 1.22 against 1.13 cm).

  python reports/chore_fitter/oracle_fit.py BEHAVE_ROOT [--profile fast] [--views-per-category 1]
      [--categories a,b] [--split test] [--workers 2] [--out DIR] [--overwrite]
"""

from __future__ import annotations

import argparse
import csv
import io
from pathlib import Path

import numpy as np

from chore_eval.behave import BehaveRoot
from chore_eval.common.atomic import write_text_atomic
from chore_eval.common.machine import machine_line
from chore_eval.common.parallel import parallel_map
from chore_eval.fitting.fit_config import fit_profile
from chore_eval.fitting.oracle import oracle_fit, oracle_view
from chore_eval.geometry.rotations import rotation_angle_deg

TARGETS = {"chamfer_human": 0.025, "chamfer_object": 0.03}
COLUMNS = ("category", "sequence", "frame", "ratio", "smpl_start_cm", "smpl_fit_cm", "object_start_cm",
           "object_fit_cm", "object_fit_body_aligned_cm", "v2v_start_cm", "v2v_fit_cm", "rotation_start_deg",
           "rotation_fit_deg", "centre_error_cm", "human_steps", "object_steps", "seconds")


def fit_one(task: tuple[str, str, str, str]) -> dict:
    root, sequence, frame, profile = task
    view = oracle_view(root, sequence, frame, 1)
    result = oracle_fit(view, fit_profile(profile), np.random.default_rng(0))
    fit, a, b = result.fit, result.init_scores, result.scores
    centre = result.prediction.obj.translation  # the object's real-frame vertex mean
    return {"category": view.category, "sequence": sequence, "frame": frame, "ratio": view.camera.ratio,
            "smpl_start_cm": 100 * a["chamfer_human"], "smpl_fit_cm": 100 * b["chamfer_human"],
            "object_start_cm": 100 * a["chamfer_object"], "object_fit_cm": 100 * b["chamfer_object"],
            "object_fit_body_aligned_cm": 100 * b["chamfer_object_body"],
            "v2v_start_cm": 100 * a["v2v_human"], "v2v_fit_cm": 100 * b["v2v_human"],
            "rotation_start_deg": float(rotation_angle_deg(fit.object_init.R, view.gt.object_rotation)),
            "rotation_fit_deg": float(rotation_angle_deg(fit.obj.R, view.gt.object_rotation)),
            "centre_error_cm": 100 * float(np.linalg.norm(centre - view.gt.object_translation)),
            "human_steps": fit.human.steps, "object_steps": sum(p.steps for p in fit.obj.phases.values()),
            "seconds": result.seconds}


def read_rows(path: Path) -> list[dict]:
    """The rows of an earlier run's CSV (numbers as floats, counts as ints), [] when there is none."""
    if not path.is_file():
        return []
    rows = []
    with path.open(newline="") as f:
        for row in csv.DictReader(f):
            rows.append({k: v if k in ("category", "sequence", "frame") else
                         (int(v) if k.endswith("_steps") else float(v)) for k, v in row.items()})
    return rows


def write_outputs(out: Path, profile: str, rows: list[dict], failures: list[str], pending: int,
                  command: str) -> str:
    """Rewrite ``oracle_<profile>.csv`` and ``.md`` with the rows so far; the markdown text."""
    buffer = io.StringIO()
    writer = csv.DictWriter(buffer, fieldnames=COLUMNS)
    writer.writeheader()
    writer.writerows(sorted(rows, key=lambda r: (r["category"], r["sequence"], r["frame"])))
    write_text_atomic(out / f"oracle_{profile}.csv", buffer.getvalue())
    text = markdown(rows, profile, command) if rows else f"# Oracle-field fits, profile `{profile}`\n"
    if pending:
        text += f"\n{pending} views not fitted yet (the run was stopped or is still going).\n"
    if failures:
        text += "\nFailed views:\n" + "".join(f"- {f}\n" for f in failures)
    write_text_atomic(out / f"oracle_{profile}.md", text)
    return text


def markdown(rows: list[dict], profile: str, command: str) -> str:
    lines = [f"# Oracle-field fits, profile `{profile}`", "",
             f"{machine_line()}; the machine was shared with other jobs, so the seconds are noisy.", "",
             f"Made by `{command}`.", "",
             "Exact fields from each view's GT meshes; start = the view's simulated FrankMocap body (6–8 cm "
             "v2v by construction) at the predicted centre and the object from the exact rotation and "
             "offset fields. Chamfer (cm) after the combined Procrustes (`chore-paper`, 10 000 samples); "
             "rotation error without symmetries (a symmetric object can show a large error at a correct "
             "fit); the object Chamfer is also given after the body-only Procrustes, since for a symmetric "
             "object the combined Procrustes pairs the vertices of a rotation the data cannot tell; centre "
             "error of the object's vertex mean in the real camera frame.", "",
             "| category | SMPL start | SMPL fit | object start | object fit | object fit (body-aligned) | "
             "v2v fit | rotation start (°) | rotation fit (°) | centre err (cm) | s |",
             "|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in sorted(rows, key=lambda r: r["category"]):
        lines.append(f"| {r['category']} | {r['smpl_start_cm']:.2f} | {r['smpl_fit_cm']:.2f} | "
                     f"{r['object_start_cm']:.2f} | {r['object_fit_cm']:.2f} | "
                     f"{r['object_fit_body_aligned_cm']:.2f} | {r['v2v_fit_cm']:.2f} | "
                     f"{r['rotation_start_deg']:.1f} | {r['rotation_fit_deg']:.1f} | "
                     f"{r['centre_error_cm']:.1f} | {r['seconds']:.0f} |")
    summary = [f"{len(rows)} views."]
    for key, name in (("chamfer_human", "SMPL"), ("chamfer_object", "object")):
        values = np.array([r[f"{'smpl' if key == 'chamfer_human' else 'object'}_fit_cm"] for r in rows])
        target = 100 * TARGETS[key]
        summary.append(f"{name} Chamfer mean {values.mean():.2f} cm, max {values.max():.2f} (target <= "
                       f"{target:.1f}: {int((values <= target).sum())}/{len(rows)} views meet it).")
    lines += ["", " ".join(summary)]
    return "\n".join(lines) + "\n"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("root", type=Path, help="BEHAVE-format root (synthetic: GT from the free body model)")
    parser.add_argument("--profile", default="fast", choices=("fast", "fast-paper", "release"))
    parser.add_argument("--views-per-category", type=int, default=1)
    parser.add_argument("--categories", default=None, help="comma-separated subset (default: all)")
    parser.add_argument("--split", default="test")
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--out", type=Path, default=Path(__file__).resolve().parent)
    parser.add_argument("--overwrite", action="store_true", help="fit every view again (default: keep the "
                        "views already in oracle_<profile>.csv)")
    args = parser.parse_args()
    root = BehaveRoot(args.root)
    wanted = set(args.categories.split(",")) if args.categories else None
    args.out.mkdir(parents=True, exist_ok=True)
    rows = [] if args.overwrite else read_rows(args.out / f"oracle_{args.profile}.csv")
    done = {(r["sequence"], r["frame"]) for r in rows}
    counts: dict[str, int] = {}
    tasks = []
    for seq in root.sequences():
        if seq.split != args.split or (wanted and seq.object not in wanted):
            continue
        for frame in seq.frames():
            if counts.get(seq.object, 0) < args.views_per_category:
                counts[seq.object] = counts.get(seq.object, 0) + 1
                if (seq.name, frame.name) not in done:
                    tasks.append((str(root.path), seq.name, frame.name, args.profile))
    command = (f"python reports/chore_fitter/oracle_fit.py {args.root} --profile {args.profile} "
               f"--views-per-category {args.views_per_category} --workers {args.workers}"
               + (f" --split {args.split}" if args.split != "test" else ""))
    failures: list[str] = []
    pending = len(tasks)
    for index, outcome in parallel_map(fit_one, tasks, workers=args.workers, desc="oracle fits", unit="view"):
        pending -= 1
        if isinstance(outcome, Exception):
            failures.append(f"{tasks[index][1]}: {type(outcome).__name__}: {outcome}")
        else:
            rows.append(outcome)
            print(f"{outcome['category']}: SMPL {outcome['smpl_fit_cm']:.2f} cm, object "
                  f"{outcome['object_fit_cm']:.2f} cm ({outcome['seconds']:.0f} s)", flush=True)
        write_outputs(args.out, args.profile, rows, failures, pending, command)
    print(write_outputs(args.out, args.profile, rows, failures, pending, command))


if __name__ == "__main__":
    main()
