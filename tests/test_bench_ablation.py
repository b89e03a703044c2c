"""benchmarks/bench_ablation.py reads an ablation's recorded stage seconds into costs per row and view."""

import importlib.util
import json
from pathlib import Path

import pytest

BENCH = Path(__file__).resolve().parents[1] / "benchmarks" / "bench_ablation.py"


def _bench():
    spec = importlib.util.spec_from_file_location("bench_ablation", BENCH)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_row_costs_per_view_from_the_state_and_the_run_records(tmp_path):
    stages = {"pred/g_full": 12.0, "scores/g_full": 0.6, "scores/a_neural_recon": 0.3, "pred/phosa": 9.0,
              "scores/phosa": 0.5, "report": 2.0}
    state = {"stages": {key: {"status": "done", "seconds": s} for key, s in stages.items()}}
    (tmp_path / "state.json").write_text(json.dumps(state))
    for name, written in (("g_full", 3), ("phosa", 2)):
        (tmp_path / "pred" / name).mkdir(parents=True)
        (tmp_path / "pred" / name / "run.json").write_text(json.dumps({"method": "x", "written": written}))
    rows = {row["row"]: row for row in _bench().row_costs(tmp_path / "state.json")}
    assert rows["g_full"]["per_view"] == pytest.approx(12.6 / 3)
    assert rows["a_neural_recon"]["views"] == 3 and rows["a_neural_recon"]["per_view"] == pytest.approx(0.1)
    assert rows["phosa"]["per_view"] == pytest.approx(9.5 / 2)
    assert rows["report"]["views"] is None and rows["report"]["total"] == 2.0
    assert rows["report"]["scores"] == 0
