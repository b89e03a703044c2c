"""chore-train under torchrun: two CPU processes (gloo) train one model with identical weights, rank 0
alone writes the run's files, and a run cut after a checkpoint resumes to the same weights."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import textwrap
from pathlib import Path

import pandas as pd
import pytest
import torch

from chore_eval.model.checkpoint import list_checkpoints, load_checkpoint
from tests.fixtures.model_items import micro_config

REPO = Path(__file__).resolve().parents[1]


#: chore-train with every checkpoint save and config.json write noted as WRITES/<what>.rank<RANK>.
WRAPPER = textwrap.dedent("""
    import os, sys
    from pathlib import Path
    from chore_eval.cli import train as cli
    from chore_eval.model import training

    def noting(what, write):
        def wrapped(path, *args, **kwargs):
            if what != "json" or Path(path).name == "config.json":
                (Path(os.environ["WRITES"]) / f"{what}.{Path(path).name}.rank{os.environ['RANK']}").touch()
            return write(path, *args, **kwargs)
        return wrapped

    training.save_checkpoint = noting("checkpoint", training.save_checkpoint)
    training.write_json_atomic = noting("json", training.write_json_atomic)
    sys.exit(cli.main(sys.argv[1:]))
""")


def _torchrun(tmp_path: Path, *args: str) -> set[str]:
    """chore-train under torchrun with two CPU processes on this machine (gloo); the run-file writes
    (checkpoints, config.json) as "<kind>.<file>.rank<r>"."""
    writes = tmp_path / f"writes{len(list(tmp_path.glob('writes*')))}"
    writes.mkdir()
    wrapper = tmp_path / "train_wrapper.py"
    wrapper.write_text(WRAPPER)
    cmd = [sys.executable, "-m", "torch.distributed.run", "--standalone", "--nproc_per_node", "2",
           str(wrapper), *args, "--device", "cpu", "--no-progress"]
    env = {**os.environ, "OMP_NUM_THREADS": "1", "WRITES": str(writes),
           "PYTHONPATH": os.pathsep.join([str(REPO), os.environ.get("PYTHONPATH", "")])}
    proc = subprocess.run(cmd, cwd=REPO, env=env, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr[-3000:]
    return {p.name for p in writes.iterdir()}


@pytest.mark.slow
def test_two_process_torchrun(micro_prep, tmp_path) -> None:
    cfg_path = tmp_path / "micro.json"
    cfg_path.write_text(json.dumps(micro_config(log_every=100, val_every=100, checkpoint_every=2).to_dict()))
    run = tmp_path / "run"
    writes = _torchrun(tmp_path, str(micro_prep), "-o", str(run), "--config", str(cfg_path), "--steps", "3")
    assert writes == {"json.config.json.rank0", "checkpoint.step_0000002.pt.rank0",
                      "checkpoint.step_0000003.pt.rank0"}, "only rank 0 writes the run's files"
    ranks = [json.loads((run / "ranks" / f"rank{r}.json").read_text()) for r in (0, 1)]
    assert [r["rank"] for r in ranks] == [0, 1]
    assert all(r["world_size"] == 2 and r["steps"] == 3 for r in ranks)
    assert ranks[0]["parameters_sha256"] == ranks[1]["parameters_sha256"]
    assert [s for s, _ in list_checkpoints(run / "checkpoints")] == [2, 3]
    state = load_checkpoint(list_checkpoints(run / "checkpoints")[-1][1])
    assert state["world_size"] == 2 and state["step"] == 3
    settings = json.loads((run / "config.json").read_text())
    assert settings["global_batch"] == 2 * settings["config"]["train"]["batch_size"]
    log = pd.read_csv(run / "log.csv")
    assert log[log["split"] == "train"]["step"].tolist() == [1, 2, 3]

    # The run cut after its step-2 checkpoint (as if the job died during step 3) resumes to step 3
    # with the uninterrupted run's weights, optimiser state and log.
    cut = tmp_path / "cut"
    shutil.copytree(run, cut)
    list_checkpoints(cut / "checkpoints")[-1][1].unlink()
    shutil.rmtree(cut / "ranks")
    writes = _torchrun(tmp_path, str(micro_prep), "-o", str(cut), "--resume")
    assert writes == {"json.config.json.rank0", "checkpoint.step_0000003.pt.rank0"}
    resumed = [json.loads((cut / "ranks" / f"rank{r}.json").read_text()) for r in (0, 1)]
    assert {r["parameters_sha256"] for r in resumed} == {ranks[0]["parameters_sha256"]}
    again = load_checkpoint(list_checkpoints(cut / "checkpoints")[-1][1])
    assert again["step"] == 3
    for name, tensor in state["model"].items():
        assert torch.equal(again["model"][name], tensor), name
    resumed_log = pd.read_csv(cut / "log.csv")
    assert resumed_log[resumed_log["split"] == "train"]["step"].tolist() == [1, 2, 3]
    train_columns = ["step", "loss", "lr"]
    pd.testing.assert_frame_equal(resumed_log[resumed_log["split"] == "train"][train_columns],
                                  log[log["split"] == "train"][train_columns])
