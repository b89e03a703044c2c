"""The CHORE fitter's cost and accuracy per profile: ``fast`` (and ``fast-paper``) against ``release``.

Part 1 (network): one view fitted by ``chore-eval run --method chore``'s code path with a network (the
given checkpoint, else the fitter's committed default ``depth-aware-1008``, else a random-weight ``tiny``
network: timings only mean something for the cost, not the result), once per profile: wall time per stage
(encode, estimates, human, object) and point queries per stage and head, with the ratio of each profile
to ``release`` (the reference run, same process, same view). ``--release-fraction F`` runs the release's
H3 and O1–O3 for a fraction F of their steps (everything else as the release: all vertices, all heads,
3 000 samples, 256² silhouette, the neural initialisation) and extrapolates each phase to its full step
count from its measured time per step (no early stop assumed); the table says so.

Part 2 (oracle): the same view (or ``--oracle-views`` views) fitted on exact fields computed from its GT
meshes (``chore_eval.fitting.oracle``) from the view's own FrankMocap and OpenPose inputs, per profile:
SMPL and object Chamfer (combined Procrustes, ``chore-paper``), SMPL v2v and the object rotation error
at the start and after the fit, so the accuracy each cut costs is measured.

Part 0 (``--speed``, alone): ``fast`` on the view with the default network, this tree against a git
revision (``--reference``, default main, unpacked with ``git archive``) and against itself at other
thread settings, each fit in a fresh process, the codes alternating, ``--repeats`` times, first alone
and then beside a process spinning on one core; the median seconds per stage, the ratio to the
reference, and whether the fitted vertices are bit-identical to the reference's.

The CPU model, its vector extensions, the torch thread count, the process CPU seconds and the load
average are printed beside every time; the machine may be shared, so compare ratios taken in one run.

  python benchmarks/bench_fit.py --speed [--reference REV] [--repeats N]
  python benchmarks/bench_fit.py [--root BEHAVE_ROOT] [--sequence S] [--frame F] [--checkpoint CKPT]
      [--random tiny|paper] [--profiles fast release] [--release-fraction F] [--no-network] [--no-oracle]
      [--oracle-views N] [--threads N]
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import torch

from chore_eval.behave import BehaveRoot
from chore_eval.common.machine import machine_line
from chore_eval.fitting.fields import CountingFields
from chore_eval.fitting.fit_config import fit_profile
from chore_eval.fitting.method import ChoreOptions, default_checkpoint, view_problem
from chore_eval.fitting.oracle import oracle_fit, oracle_view

STAGES = ("encode", "estimates", "human", "object")


def random_checkpoint(folder: Path, name: str = "tiny") -> Path:
    """A random-weight depth-aware checkpoint (seed 0) of the named configuration (``tiny``, or
    ``paper``: the release's network size in the toolkit's format), for timings without a trained
    network."""
    from chore_eval.model.checkpoint import save_checkpoint
    from chore_eval.model.config import named_config, with_variant
    from chore_eval.model.network import ChoreNet

    torch.manual_seed(0)
    config = with_variant(named_config(name), "depth-aware")
    net = ChoreNet(config.model)
    state = {"model": net.state_dict(), "config": config.to_dict(), "variant": "depth-aware"}
    return save_checkpoint(folder / f"random-{name}.pt", state)


def small_dataset(folder: Path) -> Path:
    """A one-frame synthetic BEHAVE tree (boxmedium, carried; 512×384) to benchmark on."""
    from chore_eval.common.parallel import ExecutionOptions
    from chore_eval.synth.generate import SynthConfig, generate

    config = SynthConfig(out_root=folder / "behave", sequences=2, frames=1, categories=("boxmedium",),
                         image_scale=0.25, seed=0, execution=ExecutionOptions(workers=1),
                         actions={"boxmedium": "carry"})
    generate(config, progress=False)
    return config.out_root


#: Each phase's step count in a configuration (the phases' names in the fit's records).
PHASE_STEPS = {"H1": ("human", "global_steps"), "H2": ("human", "pose_steps"), "H3": ("human", "kpt_steps"),
               "O1": ("obj", "udf_steps"), "O2": ("obj", "sil_steps"), "O3": ("obj", "contact_steps")}


def full_steps(profile: str) -> dict[str, int]:
    config = fit_profile(profile)
    return {name: getattr(getattr(config, section), key) for name, (section, key) in PHASE_STEPS.items()}


def cut_steps(profile: str, fraction: float) -> tuple[tuple[int, int, int], tuple[int, int, int]]:
    """H1–H3 and O1–O3 step counts with H3 and O1–O3 cut to ``fraction`` (at least 10 steps each)."""
    steps = full_steps(profile)
    cut = {k: v if k in ("H1", "H2") else max(10, round(v * fraction)) for k, v in steps.items()}
    return (cut["H1"], cut["H2"], cut["H3"]), (cut["O1"], cut["O2"], cut["O3"])


def network_run(root: BehaveRoot, seq, frame, kinect: int, checkpoint: str, profile: str,
                fraction: float = 1.0) -> dict:
    """One fit with ``profile`` (its H3 and object phases cut to ``fraction`` when < 1); per stage the
    measured seconds and, with a cut, the seconds extrapolated to the profile's full step counts."""
    human_steps = object_steps = None
    if fraction < 1:
        human_steps, object_steps = cut_steps(profile, fraction)
    options = ChoreOptions(checkpoint=checkpoint, profile=profile, device="cpu", human_steps=human_steps,
                           object_steps=object_steps)
    start, cpu_start = time.perf_counter(), time.process_time()
    view = view_problem(root, frame, kinect, root.calibration(seq, kinect), options)
    encode = time.perf_counter() - start
    counted = CountingFields(view.problem.fields)
    fit = view.fit(np.random.default_rng(0), counted)
    phases = {**fit.human.phases, **(fit.obj.phases if fit.obj else {})}
    row = {"encode": encode, **fit.timings, "total": encode + sum(fit.timings.values()),
           "queries": fit.queries, "precision": view.network.predictor.precision.describe(),
           "steps": {k: p.steps for k, p in phases.items()}, "fraction": fraction,
           "cpu": time.process_time() - cpu_start, "load": load_average()}
    if fraction < 1:  # each phase's time per step × its full step count, the rest of the stage as run
        full = full_steps(profile)
        extra = {stage: 0.0 for stage in ("human", "object")}
        for name, p in phases.items():
            if p.steps:
                extra["human" if name.startswith("H") else "object"] += p.seconds / p.steps * \
                    (full[name] - p.steps)
        for stage, seconds in extra.items():
            row[stage] = row.get(stage, 0.0) + seconds
        row["total"] += sum(extra.values())
        row["extrapolated_steps"] = full
    return row


def load_average() -> float:
    """The 1-minute load average (nan where the system has none)."""
    try:
        return os.getloadavg()[0]
    except OSError:
        return float("nan")


def print_network(rows: dict[str, dict], reference: str) -> None:
    names = list(rows)
    print("\n| stage | " + " | ".join(f"{n} (s)" for n in names) + " | "
          + " | ".join(f"{n}/{reference}" for n in names if n != reference) + " |")
    print("|---" * (1 + 2 * len(names) - 1) + "|")
    for stage in (*STAGES, "total"):
        times = [rows[n].get(stage, float("nan")) for n in names]
        ratios = [rows[n].get(stage, np.nan) / rows[reference].get(stage, np.nan)
                  for n in names if n != reference]
        print(f"| {stage} | " + " | ".join(f"{t:.2f}" for t in times) + " | "
              + " | ".join(f"{r:.3f}" for r in ratios) + " |")
    for n in names:
        if rows[n]["fraction"] < 1:
            print(f"\n{n}: H3 and O1–O3 run for {rows[n]['fraction']:g} of their steps ({rows[n]['steps']}); "
                  f"human, object and total extrapolated per phase to {rows[n]['extrapolated_steps']} steps "
                  "(no early stop)")
    print("\nprocess CPU seconds (all threads, as run, not extrapolated) and the load average at the end: "
          + "; ".join(f"{n} {rows[n]['cpu']:.1f} s, load {rows[n]['load']:.1f}" for n in names))
    print("\npoint queries (points × heads evaluated) per stage, for the steps actually run:")
    for n in names:
        q = rows[n]["queries"]
        print(f"  {n}: " + ", ".join(f"{stage} {q[stage]['points']:,} ({q[stage]['calls']} calls)"
                                    for stage in q) + f"; steps {rows[n]['steps']}; {rows[n]['precision']}")


#: One timed fit in a fresh process, with only the API that the reference revision has too: argv root,
#: sequence, frame, kinect, checkpoint, torch threads (0: the code's own default; else torch's for the
#: encoder and the fit's too where the code has ``ChoreOptions.threads``), output .npz.
TIMED_FIT = r"""
import json, sys, time
import numpy as np, torch
from chore_eval.behave import BehaveRoot
from chore_eval.fitting.method import ChoreOptions, view_problem
root, seq, frame, kinect, ckpt, threads, out = sys.argv[1:8]
extra = {}
if int(threads):
    torch.set_num_threads(int(threads))
    extra = {"threads": int(threads)} if "threads" in ChoreOptions.__dataclass_fields__ else {}
root = BehaveRoot(root); s = root.sequence(seq); f = s.frame(frame); kinect = int(kinect)
start = time.perf_counter(); cpu = time.process_time()
problem = view_problem(root, f, kinect, root.calibration(s, kinect), ChoreOptions(checkpoint=ckpt,
                       profile="fast", device="cpu", **extra))
encode = time.perf_counter() - start
fit = problem.fit(np.random.default_rng(0))
row = {"encode": encode, **fit.timings, "total": time.perf_counter() - start,
       "cpu": time.process_time() - cpu, "threads": getattr(problem, "threads", torch.get_num_threads())}
np.savez(out, human=fit.human.vertices, object=fit.obj.vertices if fit.obj else np.zeros((0, 3)))
print(json.dumps(row))
"""


def reference_tree(revision: str, folder: Path) -> Path:
    """The toolkit at git ``revision`` unpacked into ``folder`` (``git archive``), to import from."""
    repo = Path(__file__).resolve().parents[1]
    folder.mkdir(parents=True)
    archive = subprocess.run(["git", "-C", str(repo), "archive", revision], check=True, capture_output=True)
    subprocess.run(["tar", "-x", "-C", str(folder)], input=archive.stdout, check=True)
    return folder


def timed_fit(tree: Path, root: Path, seq: str, frame: str, kinect: int, checkpoint: str, threads: int,
              out: Path, env: dict[str, str] | None = None) -> dict:
    """One ``fast`` fit of one view in a fresh process importing the toolkit from ``tree``."""
    environ = {**os.environ, "PYTHONPATH": str(tree), **(env or {})}
    done = subprocess.run([sys.executable, "-c", TIMED_FIT, str(root), seq, frame, str(kinect), checkpoint,
                           str(threads), str(out)], check=True, capture_output=True, text=True, env=environ)
    return json.loads(done.stdout.strip().splitlines()[-1])


class BusyCore:
    """A co-running load: one process spinning on a core while the context is open."""

    def __enter__(self) -> BusyCore:
        self.process = subprocess.Popen([sys.executable, "-c", "while True: pass"])
        return self

    def __exit__(self, *exc: object) -> None:
        self.process.kill()
        self.process.wait()


def speed_comparison(root: Path, seq: str, frame: str, kinect: int, checkpoint: str, reference: str,
                     repeats: int, tmp: Path, variants: list[tuple[str, bool, int, dict[str, str]]]) -> None:
    """``fast`` on one view, this tree against ``reference`` (git revision) in alternating fresh
    processes, alone and beside a :class:`BusyCore`: the median seconds per stage of ``repeats`` runs and
    the ratio to the first variant; and whether the fitted vertices are bit-identical to its (else the
    largest difference, metres). ``variants``: (name, whether it runs ``reference``'s code, torch threads
    (0: the code's default), environment)."""
    trees = {True: reference_tree(reference, tmp / "reference"), False: Path(__file__).resolve().parents[1]}
    codes = [(name, trees[is_ref], threads, env) for name, is_ref, threads, env in variants]
    first = codes[0][0]
    for condition in ("alone", "busy core"):
        rows: dict[str, list[dict]] = {name: [] for name, *_ in codes}
        loads = []
        for r in range(repeats):
            for name, tree, threads, env in codes:
                out = tmp / f"{name}-{r}.npz"
                with BusyCore() if condition == "busy core" else contextlib.nullcontext():
                    row = timed_fit(tree, root, seq, frame, kinect, checkpoint, threads, out, env)
                rows[name].append(row)
                loads.append(load_average())
        print(f"\n{condition}: median of {repeats} alternating runs, seconds (load average "
              f"{min(loads):.1f}–{max(loads):.1f} during the runs)")
        print("| code | fit threads | " + " | ".join(STAGES) + f" | total | CPU s | total / {first} | "
              f"vertices vs {first} |")
        print("|---" * 10 + "|")
        base = statistics.median(row["total"] for row in rows[first])
        ref_fit = np.load(tmp / f"{first}-0.npz")
        for name, *_ in codes:
            med = {k: statistics.median(row[k] for row in rows[name]) for k in (*STAGES, "total", "cpu")}
            fit = np.load(tmp / f"{name}-0.npz")
            diff = max(float(np.abs(fit[k] - ref_fit[k]).max(initial=0.0)) for k in ("human", "object"))
            same = all(np.array_equal(fit[k], ref_fit[k]) for k in ("human", "object"))
            print(f"| {name} | {rows[name][0]['threads']} | " + " | ".join(f"{med[k]:.2f}" for k in STAGES)
                  + f" | {med['total']:.2f} | {med['cpu']:.1f} | {med['total'] / base:.3f} | "
                  + ("identical" if same else f"max {diff:.2e} m") + " |")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--root", type=Path, default=None, help="BEHAVE-format root (default: a synthetic "
                        "one-category tree made in a temporary folder)")
    parser.add_argument("--sequence", default=None, help="sequence (default: the first test sequence)")
    parser.add_argument("--frame", default=None, help="frame (default: the sequence's first)")
    parser.add_argument("--kinect", type=int, default=1)
    parser.add_argument("--checkpoint", default=None, help="network checkpoint (default: the committed "
                        "depth-aware-1008 reference, else a random-weight tiny network)")
    parser.add_argument("--random", choices=("tiny", "paper"), default=None,
                        help="time a random-weight network of this size instead (seed 0; paper: the "
                             "release's network size in the toolkit's format and test input)")
    parser.add_argument("--profiles", nargs="+", default=["fast", "release"],
                        choices=("fast", "fast-paper", "release"))
    parser.add_argument("--release-fraction", type=float, default=1.0,
                        help="run release's H3 and O1-O3 for this fraction of their steps and extrapolate "
                             "(default 1: the full release; it takes tens of minutes on 2 CPU cores)")
    parser.add_argument("--no-network", action="store_true", help="skip part 1")
    parser.add_argument("--no-oracle", action="store_true", help="skip part 2")
    parser.add_argument("--oracle-views", type=int, default=1, help="test views fitted on oracle fields")
    parser.add_argument("--threads", type=int, default=None, help="torch threads (default: torch's)")
    parser.add_argument("--speed", action="store_true", help="only part 0: fast against --reference, "
                        "alone and beside a busy core, in fresh processes (the default network)")
    parser.add_argument("--reference", default="main", help="git revision of part 0's reference run")
    parser.add_argument("--repeats", type=int, default=3, help="part 0's alternating runs per code")
    parser.add_argument("--variants", nargs="+", default=["ref", "ref-1", "this", "this-2", "this-2-passive"],
                        choices=("ref", "ref-1", "ref-2", "this", "this-2", "this-2-passive"),
                        help="part 0's codes, the first the ratios' base: ref = --reference at its own "
                             "threads, -N at N torch threads, passive = OMP_WAIT_POLICY=PASSIVE")
    args = parser.parse_args()
    if args.threads:
        torch.set_num_threads(args.threads)
    reference = "release" if "release" in args.profiles else args.profiles[0]
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        root = BehaveRoot(args.root or small_dataset(tmp))
        seqs = [s for s in root.sequences() if s.split == "test"] or root.sequences()
        seq = root.sequence(args.sequence) if args.sequence else seqs[0]
        frame = seq.frame(args.frame) if args.frame else seq.frames()[0]
        print(f"{machine_line()}, torch threads {torch.get_num_threads()} (the machine may be shared)")
        print(f"view {seq.name}/{frame.name}/k{args.kinect} ({seq.object})")
        if args.speed:
            checkpoint = str(args.checkpoint or default_checkpoint())
            print(f"network: {checkpoint}; reference: {args.reference}")
            passive = {"OMP_WAIT_POLICY": "PASSIVE"}
            known = {"ref": (args.reference, True, 0, {}),
                     "ref-1": (f"{args.reference}, 1 thread", True, 1, {}),
                     "ref-2": (f"{args.reference}, 2 threads", True, 2, {}), "this": ("this", False, 0, {}),
                     "this-2": ("this, 2 threads", False, 2, {}),
                     "this-2-passive": ("this, 2 threads, passive wait", False, 2, passive)}
            variants = [known[name] for name in args.variants]
            speed_comparison(root.path, seq.name, frame.name, args.kinect, checkpoint, args.reference,
                             args.repeats, tmp, variants)
            return
        if not args.no_network:
            if args.random and args.checkpoint:
                parser.error("--random and --checkpoint exclude each other")
            checkpoint = (random_checkpoint(tmp, args.random) if args.random else
                          args.checkpoint or default_checkpoint() or random_checkpoint(tmp))
            print(f"network: {checkpoint}")
            rows = {p: network_run(root, seq, frame, args.kinect, str(checkpoint), p,
                                   args.release_fraction if p == "release" else 1.0) for p in args.profiles}
            print_network(rows, reference)
        if not args.no_oracle:
            views = [(seq, frame)] + [(s, s.frames()[0]) for s in seqs if s.name != seq.name]
            print("\noracle fields (exact, from the GT meshes); Chamfer after the combined Procrustes, cm:")
            print("| profile | view | SMPL start | SMPL fit | object start | object fit | v2v fit | "
                  "rotation start (°) | rotation fit (°) | seconds |")
            print("|---|---|---|---|---|---|---|---|---|---|")
            for profile in args.profiles:
                for s, f in views[: args.oracle_views]:
                    view = oracle_view(root, s.name, f.name, args.kinect)
                    result = oracle_fit(view, fit_profile(profile), np.random.default_rng(0))
                    a, b = result.init_scores, result.scores
                    print(f"| {profile} | {s.object} | {100 * a['chamfer_human']:.2f} | "
                          f"{100 * b['chamfer_human']:.2f} | {100 * a.get('chamfer_object', np.nan):.2f} | "
                          f"{100 * b.get('chamfer_object', np.nan):.2f} | {100 * b['v2v_human']:.2f} | "
                          f"{a.get('rotation_error', np.nan):.1f} | {b.get('rotation_error', np.nan):.1f} | "
                          f"{result.seconds:.1f} |")


if __name__ == "__main__":
    main()
