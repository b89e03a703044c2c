"""chore-train under torchrun: two CPU processes (gloo) train one model with identical weights."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pandas as pd
import pytest

from chore_eval.model.checkpoint import list_checkpoints, load_checkpoint
from tests.fixtures.model_items import micro_config

REPO = Path(__file__).resolve().parents[1]


@pytest.mark.slow
def test_two_process_torchrun(micro_prep, tmp_path) -> None:
    cfg_path = tmp_path / "micro.json"
    cfg_path.write_text(json.dumps(micro_config(log_every=100, val_every=100, checkpoint_every=2).to_dict()))
    run = tmp_path / "run"
    cmd = [
        sys.executable,
        "-m",
        "torch.distributed.run",
        "--standalone",
        "--nproc_per_node",
        "2",
        "-m",
        "chore_eval.cli.train",
        str(micro_prep),
        "-o",
        str(run),
        "--config",
        str(cfg_path),
        "--steps",
        "3",
        "--device",
        "cpu",
        "--no-progress",
    ]
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    proc = subprocess.run(cmd, cwd=REPO, env=env, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr[-3000:]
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
