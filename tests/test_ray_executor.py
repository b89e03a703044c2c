"""``--executor ray`` end to end, on a local Ray the module starts (2 CPUs): every command writes the
local executor's bytes; a task whose worker is killed is retried, one whose worker keeps dying is
recorded; a driver killed mid-run leaves only complete files and the next run finishes the rest.

The whole module is skipped when Ray is not installed (``pip install 'chore-toolkit[ray]'``).
"""

from __future__ import annotations

import dataclasses
import json
import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pandas as pd
import pytest

ray = pytest.importorskip("ray", reason="Ray is not installed (pip install 'chore-toolkit[ray]'), so "
                                        "--executor ray cannot be tested")

from chore_eval.ablation.runner import AblationOptions, StageCalls, run_ablation  # noqa: E402
from chore_eval.cli.eval import main as eval_main  # noqa: E402
from chore_eval.common.parallel import ExecutionOptions  # noqa: E402
from chore_eval.common.ray_executor import LOCAL_SYSTEM_CONFIG  # noqa: E402
from chore_eval.model.variants import DEPTH_AWARE  # noqa: E402
from chore_eval.synth.generate import generate  # noqa: E402
from preprocessing import pipeline  # noqa: E402
from preprocessing.cli import main as prep_main  # noqa: E402
from preprocessing.manifest import read_manifest, row_key  # noqa: E402
from preprocessing.prepare import PrepConfig, prepare_item  # noqa: E402
from preprocessing.targets import QuerySettings  # noqa: E402
from tests.fixtures.model_items import micro_checkpoint  # noqa: E402
from tests.fixtures.synth_tree import synth_fixture_config  # noqa: E402

pytestmark = pytest.mark.slow

REPO = Path(__file__).resolve().parents[1]
#: Small items: the tests are about where they are computed, not about their content.
PREP = PrepConfig(variants=(DEPTH_AWARE,), queries=QuerySettings(counts=(100, 200, 200)), resolution=32)
PREP_ARGS = ["--kinects", "1", "--points", "100,200,200", "--resolution", "32", "--variant", DEPTH_AWARE]
LOCAL = ExecutionOptions(workers=1)

# The wrappers below are sent to the workers by value (they live in a test module).
ray.cloudpickle.register_pickle_by_value(sys.modules[__name__])


@pytest.fixture(scope="module")
def cluster() -> str:
    """A local Ray with 2 CPUs for this module; its address (what --ray-address takes). Ray gives its
    raylet 30 s to register, which a busy machine may miss: a second try then finds the files cached."""
    for attempt in (1, 2, 3):
        try:
            ray.init(num_cpus=2, include_dashboard=False, object_store_memory=80 * 2**20,
                     log_to_driver=False, configure_logging=False, _system_config=LOCAL_SYSTEM_CONFIG)
            break
        except Exception:
            ray.shutdown()
            if attempt == 3:
                raise
    yield ray.get_runtime_context().gcs_address
    ray.shutdown()


def _files(root: Path, skip: tuple[str, ...] = ("provenance.json",)) -> dict[str, bytes]:
    """Relative path → bytes of every file under ``root`` (no temporaries, none of ``skip``)."""
    return {str(p.relative_to(root)): p.read_bytes() for p in sorted(root.rglob("*"))
            if p.is_file() and p.name not in skip and not p.name.startswith(".tmp-")}


def _items(out: Path) -> dict[str, bytes]:
    return {k: v for k, v in _files(out).items() if k.endswith(".npz")}


def _manifest(out: Path) -> pd.DataFrame:
    """The manifest without its timing column, one row per (item, variant) in a fixed order."""
    rows = read_manifest(out / "manifest.csv")
    assert len({row_key(r) for r in rows}) == len(rows), "a manifest row is duplicated"
    frame = pd.DataFrame(rows).drop(columns=["seconds"])
    return frame.sort_values(["item", "variant"]).reset_index(drop=True)


@pytest.fixture(scope="module")
def local_prep(synth_root: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The reference: chore-prep of the session tree's Kinect 1 views with the local executor."""
    out = tmp_path_factory.mktemp("prep") / "local"
    summary = pipeline.prepare_dataset(synth_root, out, PREP, kinects=[1], execution=LOCAL, progress=False)
    assert summary.done == 6 and summary.failed == 0
    return out


def test_synth_on_ray_writes_the_local_bytes(cluster, synth_root, tmp_path):
    config = dataclasses.replace(synth_fixture_config(tmp_path / "behave"),
                                 execution=ExecutionOptions(executor="ray", ray_address=cluster))
    generate(config, progress=False)
    assert _files(tmp_path / "behave") == _files(synth_root)


def test_prep_on_ray_writes_the_local_bytes(cluster, synth_root, local_prep, tmp_path):
    out = tmp_path / "ray"
    assert prep_main([str(synth_root), "-o", str(out), *PREP_ARGS, "--executor", "ray",
                      "--ray-address", cluster]) == 0
    assert _items(out) == _items(local_prep) and len(_items(out)) == 6
    pd.testing.assert_frame_equal(_manifest(out), _manifest(local_prep))


def test_run_and_score_on_ray_write_the_local_bytes(cluster, synth_root, tmp_path):
    outputs = {}
    executions = {"local": ["--workers", "1"], "ray": ["--executor", "ray", "--ray-address", cluster]}
    for name, execution in executions.items():
        pred, score = tmp_path / name / "pred", tmp_path / name / "score"
        assert eval_main(["run", "--method", "naive", str(synth_root), "-o", str(pred), "--split", "all",
                          *execution]) == 0
        assert eval_main(["score", str(pred), "--gt", str(synth_root), "-o", str(score), "--split", "all",
                          *execution]) == 0
        # score.json and report.md name the prediction folder: compare them with it replaced
        outputs[name] = {k: v.replace(str(tmp_path / name).encode(), b"<OUT>")
                         for k, v in _files(tmp_path / name).items()}
    assert outputs["ray"] == outputs["local"]
    frames = pd.read_csv(tmp_path / "ray" / "score" / "frames.csv")
    assert len(frames) == 6 and (frames["status"] != "failed").all()
    assert sum(k.endswith("object.pkl") for k in outputs["ray"]) == 6


def _without_timings(record):
    """A JSON record without its wall-clock fields (the only part of a fit record that varies)."""
    if isinstance(record, dict):
        return {k: _without_timings(v) for k, v in record.items() if k not in ("timings", "seconds")}
    if isinstance(record, list):
        return [_without_timings(v) for v in record]
    return record


def test_the_chore_fitter_on_ray_writes_the_local_predictions(cluster, synth_root, tiny_checkpoint, tmp_path):
    outputs = {}
    for name, execution in {"local": ["--workers", "1"],
                            "ray": ["--executor", "ray", "--ray-address", cluster]}.items():
        pred = tmp_path / name
        assert eval_main(["run", "--method", "chore", str(synth_root), "-o", str(pred),
                          "--chore-checkpoint", str(tiny_checkpoint), "--chore-human-steps", "1,1,1",
                          "--chore-object-steps", "1,1,1", "--chore-save-neural", *execution]) == 0
        outputs[name] = {k: json.loads(v) if k.endswith(".json") else v for k, v in _files(pred).items()}
        for key in [k for k in outputs[name] if k.endswith(".json")]:
            outputs[name][key] = _without_timings(outputs[name][key])
    assert sum(k.endswith("k1.chore.json") for k in outputs["ray"]) >= 2
    assert sum(k.endswith("k1.neural.npz") for k in outputs["ray"]) >= 2
    assert outputs["ray"] == outputs["local"]


def test_the_ablation_on_ray_gives_the_local_tables(cluster, synth_root, tmp_path):
    checkpoints = tmp_path / "ckpt"
    micro_checkpoint(checkpoints / "depth-aware.pt")
    reports, default = {}, StageCalls()
    for name, execution in {"local": {"workers": 1},
                            "ray": {"executor": "ray", "ray_address": cluster}}.items():
        executors: list[str] = []  # where each prediction and scoring stage was asked to run

        def predict(run, options, executors=executors):
            executors.append(run.execution.executor)
            return default.predict(run, options)

        def score(config, output, dataset, execution, executors=executors):
            executors.append(execution.executor)
            return default.score(config, output, dataset, execution)

        options = AblationOptions(behave_root=synth_root, out=tmp_path / name, checkpoints=checkpoints,
                                  rows=("a", "g"), baselines=("naive", "mocap"), resamples=50,
                                  fit_args=("--chore-human-steps", "1,1,1", "--chore-object-steps", "1,1,1"),
                                  **execution)
        summary = run_ablation(options, calls=StageCalls(predict=predict, score=score))
        assert {s["status"] for s in summary.stages.values()} == {"done"}
        assert executors == [options.executor] * 6  # g, naive and mocap: each predicted and scored
        frames = pd.read_csv(tmp_path / name / "scores" / "g_full" / "frames.csv")
        assert len(frames) == 2 and (frames["status"] == "scored").all()
        reports[name] = {k: v.replace(str(tmp_path / name).encode(), b"<OUT>")
                         for k, v in _files(tmp_path / name / "report").items()}
    assert set(reports["ray"]) >= {"ablation.md", "ablation.csv", "table1.md", "table2.md", "orderings.csv"}
    assert reports["ray"] == reports["local"]


# ---- faults ----------------------------------------------------------------------------------------

def _dying_prepare(task, marks: Path, once: str, always: str):
    """prepare_item, except that the worker of item ``once`` is killed mid-way on its first attempt and
    the worker of item ``always`` on every attempt (each attempt leaves a mark)."""
    if task.item in (once, always):
        attempt = len(list(marks.glob(f"{task.item.replace('/', '_')}.*"))) + 1
        (marks / f"{task.item.replace('/', '_')}.{attempt}").touch()
        if task.item == always or attempt == 1:
            # Half an item written to a temporary name, then the process dies as if killed.
            folder = Path(task.out) / DEPTH_AWARE / task.sequence / task.frame
            folder.mkdir(parents=True, exist_ok=True)
            (folder / f".tmp-k{task.kinect}.npz.half").write_bytes(b"PK\x03\x04 half")
            os.kill(os.getpid(), signal.SIGKILL)
    return prepare_item(task)


def test_a_killed_task_is_retried_and_one_that_keeps_dying_is_recorded(cluster, synth_root, local_prep,
                                                                        tmp_path, monkeypatch):
    reference = _manifest(local_prep)
    once, always = reference["item"].iloc[1], reference["item"].iloc[4]
    marks = tmp_path / "marks"
    marks.mkdir()
    monkeypatch.setattr(pipeline, "prepare_item",
                        lambda task: _dying_prepare(task, marks, once, always))
    out = tmp_path / "ray"
    execution = ExecutionOptions(executor="ray", ray_address=cluster, max_retries=1)
    summary = pipeline.prepare_dataset(synth_root, out, PREP, kinects=[1], execution=execution,
                                       progress=False)
    assert (summary.done, summary.failed) == (5, 1)
    tag = {item: item.replace("/", "_") for item in (once, always)}
    assert sorted(p.name for p in marks.iterdir()) == sorted(
        [f"{tag[once]}.1", f"{tag[once]}.2", f"{tag[always]}.1", f"{tag[always]}.2"])
    manifest = _manifest(out)
    failed = manifest[manifest["status"] == "failed"]
    assert failed["item"].tolist() == [always]
    assert "WorkerLostError: its Ray worker died on all 2 attempts" in failed["reason"].iloc[0]
    expected = {k: v for k, v in _items(local_prep).items() if k != f"{DEPTH_AWARE}/{always}.npz"}
    assert _items(out) == expected and len(expected) == 5
    assert not list(out.rglob(".tmp-*")), "the dead attempts' temporaries were not removed"

    monkeypatch.setattr(pipeline, "prepare_item", prepare_item)  # the next run: the worker lives
    summary = pipeline.prepare_dataset(synth_root, out, PREP, kinects=[1], execution=execution,
                                       progress=False)
    assert (summary.done, summary.kept, summary.failed) == (6, 5, 0)
    assert _items(out) == _items(local_prep)
    pd.testing.assert_frame_equal(_manifest(out).drop(columns="reason"), reference.drop(columns="reason"))


DRIVER = textwrap.dedent("""
    import sys, time
    from preprocessing import cli, pipeline
    from preprocessing.prepare import prepare_item

    def slow_prepare(task):  # slow enough that the driver is killed before the run ends
        time.sleep(3.0)
        return prepare_item(task)

    pipeline.prepare_item = slow_prepare
    sys.exit(cli.main(sys.argv[1:]))
""")


def test_a_killed_driver_leaves_complete_files_and_the_next_run_finishes(cluster, synth_root, local_prep,
                                                                         tmp_path):
    out = tmp_path / "ray"
    command = [sys.executable, "-c", DRIVER, str(synth_root), "-o", str(out), *PREP_ARGS,
               "--executor", "ray", "--ray-address", cluster]
    log = tmp_path / "driver.log"
    with open(log, "wb") as stderr:
        driver = subprocess.Popen(command, cwd=REPO, stdout=stderr, stderr=stderr,
                                  env={**os.environ, "PYTHONPATH": os.pathsep.join(sys.path)})
        deadline = time.monotonic() + 400
        while not _items(out) and driver.poll() is None and time.monotonic() < deadline:
            time.sleep(0.2)
        driver.send_signal(signal.SIGKILL)
        driver.wait()
    assert driver.returncode == -signal.SIGKILL, log.read_text(errors="replace")[-2000:]
    done_before = _items(out)
    assert 0 < len(done_before) < 6, "the driver was not killed mid-run"
    reference = _items(local_prep)
    assert all(reference[k] == v for k, v in done_before.items()), "a killed run left a broken item"

    summary = pipeline.prepare_dataset(synth_root, out, PREP, kinects=[1],
                                       execution=ExecutionOptions(executor="ray", ray_address=cluster),
                                       progress=False)
    assert summary.done == 6 and summary.failed == 0 and summary.kept >= len(done_before)
    assert _items(out) == reference
    assert not list(out.rglob(".tmp-*"))
    pd.testing.assert_frame_equal(_manifest(out).drop(columns="reason"),
                                  _manifest(local_prep).drop(columns="reason"))
