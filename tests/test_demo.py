"""``python -m chore_eval.demo``: its output stays out of the committed reference, its last lines compare
with it, and the kernel pins apply only where the CPU can take them."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import pandas as pd
import pytest

from chore_eval import demo
from chore_eval.common.provenance import source_digest
from chore_eval.common.stages import command_line
from chore_eval.evaluation.reference_check import TABLES


def test_kernel_pins_need_the_cpu_flags_and_yield_to_the_users_setting():
    haswell = frozenset({"avx2", "fma", "sse4_2"})
    assert demo.pinned_kernels(haswell, {}) == {"OPENBLAS_CORETYPE": "Haswell"}
    assert demo.pinned_kernels(haswell, {"OPENBLAS_CORETYPE": "SkylakeX"}) == {}
    assert demo.pinned_kernels(frozenset({"sse4_2", "avx"}), {}) == {}
    assert demo.pinned_kernels(None, {}) == {}


def test_the_reference_names_each_folders_cpu_when_they_differ(tmp_path):
    for folder, cpu in (("demo", "Intel Xeon"), ("ablation", "AMD EPYC")):
        (tmp_path / folder).mkdir()
        record = {"cpu": cpu, "instruction_sets": ["avx2"]}
        (tmp_path / folder / demo.MACHINE_FILE).write_text(json.dumps(record))
    assert demo._reference_machines(tmp_path) == "Intel Xeon (avx2) for demo/, AMD EPYC (avx2) for ablation/"
    (tmp_path / "demo" / demo.MACHINE_FILE).unlink()
    assert "a CPU it does not record" in demo._reference_machines(tmp_path)
    shutil.copy(tmp_path / "ablation" / demo.MACHINE_FILE, tmp_path / "demo" / demo.MACHINE_FILE)
    assert demo._reference_machines(tmp_path) == "AMD EPYC (avx2)"


def test_the_demo_refuses_to_write_into_the_reference(tmp_path, capsys):
    with pytest.raises(SystemExit) as info:
        demo.main(["--out", str(tmp_path / "ref" / "run"), "--reference", str(tmp_path / "ref")])
    assert info.value.code == 2 and "make reference" in capsys.readouterr().err


def _copy_reference(root):
    for spec in TABLES:
        (root / spec.path).parent.mkdir(parents=True, exist_ok=True)
        shutil.copy(demo.REFERENCE / spec.path, root / spec.path)
    shutil.copy(demo.REFERENCE / demo.TOLERANCE_FILE, root / demo.TOLERANCE_FILE)


def test_the_committed_reference_matches_itself_and_a_changed_copy_does_not(tmp_path, capsys):
    ref, run = tmp_path / "ref", tmp_path / "run"
    _copy_reference(ref)
    _copy_reference(run)
    assert demo.compare_with_reference(run, ref) == 0
    out = capsys.readouterr().out.splitlines()
    n = len(TABLES)
    assert out[-1] == (f"demo: these numbers match the committed reference ({n} identical, "
                       f"0 within tolerance, 0 different beyond tolerance of {n} tables)")
    assert sum(line.endswith(": identical") for line in out) == len(TABLES)

    summary = pd.read_csv(run / "demo/summary.csv")
    row = (summary.method == "chore") & (summary.metric == "chamfer_object")
    summary.loc[row, "mean"] += 5.0  # 5 cm: far beyond any measured spread
    summary.to_csv(run / "demo/summary.csv", index=False, float_format="%.9g")
    assert demo.compare_with_reference(run, ref) == demo.EXIT_BEYOND
    out = capsys.readouterr().out.splitlines()
    assert "do NOT match" in out[-1]
    assert any(line.startswith("demo/summary.csv: different beyond tolerance") for line in out)
    assert any("chore chamfer_object mean" in line and "difference 5 cm" in line for line in out)


class _Commands:
    """Stub console commands: record each (program, argv) and make the files the real one would."""

    def __init__(self, work, skip=("naive",)):
        self.work, self.skip, self.calls, self.status, self.content = work, skip, [], {}, "{}"

    def __call__(self, program, argv):
        self.calls.append((program, list(argv)))
        key = "ablation" if argv[0] == "--ablation" else argv[0] if program == "chore-eval" else program
        if key == "chore-synth":
            (self.work / "behave").mkdir(parents=True)
            (self.work / "behave" / "split.json").write_text("{}")
        elif key == "chore-prep" and "-o" in argv:
            (self.work / "prep").mkdir(exist_ok=True)
        elif key == "ablation":
            report = argv[argv.index("--report-dir") + 1]
            for method in ("mocap", "phosa", "naive"):
                if method not in self.skip:
                    pred = self.work / "ablation" / "pred" / method
                    pred.mkdir(parents=True, exist_ok=True)
                    (pred / "run.json").write_text(self.content)
            (Path(report)).mkdir(parents=True, exist_ok=True)
            (Path(report) / "ablation.md").write_text("")
        elif key in ("run", "score", "report"):
            out = Path(argv[argv.index("-o") + 1])
            out.mkdir(parents=True, exist_ok=True)
            (out / {"run": "run.json", "score": "frames.csv", "report": "report.md"}[key]).write_text("{}")
        return self.status.get(key, (0, ""))

    def names(self):
        """The stage of each call since the last look."""
        calls, self.calls = self.calls, []
        return [("ablation" if a[0] == "--ablation" else a[0] if p == "chore-eval" else p) +
                ("" if p != "chore-eval" or a[0] != "score" else f" {a[a.index('--method') + 1]}")
                for p, a in calls]


@pytest.fixture
def quick_machine(monkeypatch):
    monkeypatch.setattr(demo, "machine_record", dict)
    monkeypatch.setattr(demo, "choose_precision", lambda _: type("P", (), {"describe": lambda self: "x"})())


def _run(tmp_path, commands, reports="reports", **kwargs):
    options = {"sequences": 8, "frames": 3, "seed": 0, "workers": None, **kwargs}
    return demo.run_demo(tmp_path, tmp_path / reports / "demo", tmp_path / reports / "ablation",
                         runner=commands, **options)


def test_the_demo_runs_the_documented_commands_and_a_rerun_skips_them(tmp_path, capsys, quick_machine):
    commands = _Commands(tmp_path)
    assert _run(tmp_path, commands) == 0
    w = str(tmp_path)
    expected = [
        ("chore-synth", [f"{w}/behave", "--sequences", "8", "--frames", "3", "--seed", "0"]),
        ("chore-prep", [f"{w}/behave", "--dry-run"]),
        ("chore-prep", [f"{w}/behave", "-o", f"{w}/prep", "--seed", "0"]),
        ("chore-eval", ["--ablation", f"{w}/behave", "-o", f"{w}/ablation", "--report-dir",
                        f"{w}/reports/ablation", "--seed", "0"]),
        ("chore-eval", ["run", "--method", "chore", f"{w}/behave", "-o", f"{w}/chore", "--seed", "0"]),
        ("chore-eval", ["score", f"{w}/ablation/pred/mocap", "--gt", f"{w}/behave", "--protocol", "body-only",
                        "--method", "mocap", "-o", f"{w}/scores/mocap"]),
        ("chore-eval", ["score", f"{w}/ablation/pred/phosa", "--gt", f"{w}/behave", "--protocol",
                        "chore-paper", "--method", "phosa", "-o", f"{w}/scores/phosa"]),
        ("chore-eval", ["score", f"{w}/chore", "--gt", f"{w}/behave", "--protocol", "chore-paper",
                        "--method", "chore", "-o", f"{w}/scores/chore"]),
        ("chore-eval", ["report", f"{w}/scores/mocap", f"{w}/scores/phosa", f"{w}/scores/chore",
                        "-o", f"{w}/reports/demo"]),
    ]
    assert commands.calls == expected
    captured = capsys.readouterr()
    assert all(f"\n{command_line(p, a)}\n" in captured.out for p, a in expected)
    assert f"no naive predictions ({w}/ablation/pred/naive): left out of the comparison" in captured.err
    state = json.loads((tmp_path / "state.json").read_text())["stages"]
    assert {n: e["status"] for n, e in state.items()} == {
        "dataset": "done", "prep/validate": "done", "prep": "done", "ablation": "done", "pred/chore": "done",
        "scores/mocap": "done", "scores/phosa": "done", "scores/chore": "done", "report": "done"}
    assert (tmp_path / "reports/demo/machine.json").is_file()

    commands.calls = []
    assert _run(tmp_path, commands, workers=2) == 0  # the worker count does not change results
    assert commands.calls == []
    out = capsys.readouterr().out
    assert "\ndemo: prep/validate skipped\n" in out and "demo: 10/10 stages" in out


def test_a_changed_input_reruns_the_stages_that_read_it(tmp_path, quick_machine):
    commands = _Commands(tmp_path)
    _run(tmp_path, commands)
    commands.names()
    commands.content = '{"written": 6}'  # the ablation, run again, predicts something else
    _run(tmp_path, commands, reports="elsewhere")
    assert commands.names() == ["ablation", "score mocap", "score phosa", "report"]

    shutil.rmtree(tmp_path / "scores" / "chore")  # an output gone: its stage runs again, nothing else changed
    _run(tmp_path, commands, reports="elsewhere")
    assert commands.names() == ["score chore"]

    with pytest.raises(SystemExit, match=r"behave was made with another configuration .*remove it to make it "
                                         r"again, or use another --out"):
        _run(tmp_path, commands, reports="elsewhere", frames=2)
    assert commands.names() == []
    shutil.rmtree(tmp_path / "behave")
    _run(tmp_path, commands, reports="elsewhere", frames=2)
    assert commands.names() == ["chore-synth", "chore-prep", "chore-prep", "ablation", "run", "score mocap",
                                "score phosa", "score chore", "report"]


def test_a_changed_toolkit_reruns_every_stage_but_the_dataset(tmp_path, quick_machine, monkeypatch):
    commands = _Commands(tmp_path)
    _run(tmp_path, commands)
    commands.names()
    monkeypatch.setattr(demo, "source_digest", lambda packages: "another toolkit")
    _run(tmp_path, commands)
    assert commands.names() == ["chore-prep", "chore-prep", "ablation", "run", "score mocap", "score phosa",
                                "score chore", "report"]


def test_the_source_digest_follows_the_code(tmp_path):
    (tmp_path / "pkg" / "sub").mkdir(parents=True)
    (tmp_path / "pkg" / "a.py").write_text("x = 1\n")
    (tmp_path / "pkg" / "sub" / "b.py").write_text("y = 2\n")
    first = source_digest(("pkg",), tmp_path)
    assert source_digest(("pkg",), tmp_path) == first
    (tmp_path / "pkg" / "sub" / "b.py").write_text("y = 3\n")
    assert source_digest(("pkg",), tmp_path) != first
    assert demo.toolkit_packages(demo.CONSOLE_SCRIPTS, demo.METHOD_GROUP) == \
        ("baselines", "chore_eval", "preprocessing")


def test_a_failed_ablation_stage_exits_1_and_runs_again_and_other_failures_stop_the_demo(tmp_path,
                                                                                          quick_machine):
    commands = _Commands(tmp_path)
    commands.status["ablation"] = (1, "")
    assert _run(tmp_path, commands) == 1
    assert commands.names()[-1] == "report"
    state = json.loads((tmp_path / "state.json").read_text())["stages"]
    assert state["ablation"]["failed_views"] == 1 and "ablation.md says which" in state["ablation"]["note"]
    del commands.status["ablation"]
    assert _run(tmp_path, commands) == 0
    assert commands.names() == ["ablation"]

    commands.status["chore-prep"] = (2, "chore-prep: error: no items")
    (tmp_path / "state.json").unlink()  # every stage again; the dataset is reused
    with pytest.raises(SystemExit, match="demo: stage prep/validate failed: chore-prep: error: no items"):
        _run(tmp_path, commands)
    assert commands.names() == ["chore-prep"]
    state = json.loads((tmp_path / "state.json").read_text())["stages"]
    assert state["dataset"]["note"].startswith("reusing") and state["prep/validate"]["status"] == "failed"
    del commands.status["chore-prep"]
    assert _run(tmp_path, commands) == 0
    assert commands.names()[:3] == ["chore-prep", "chore-prep", "ablation"]
