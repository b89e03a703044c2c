"""The resumable stage runner (``chore_eval.common.stages``) on stub stages: skip what finished, redo what
changed, refuse a guarded output made with other inputs, dependencies, re-planning, commands."""

from __future__ import annotations

import json
import sys

import pytest

from chore_eval.common.stages import (
    Stage,
    StageError,
    StageFailed,
    StageRunner,
    command_line,
    duration,
    fingerprint,
    run_command,
    run_console,
    without_options,
)


def _stage(name, calls, inputs=None, **kwargs):
    def execute():
        calls.append(name)
        return f"{name} made"

    return Stage(name, "work", 2, lambda: dict(inputs or {}), execute, **kwargs)


def test_a_finished_stage_is_skipped_and_a_changed_one_runs_again(tmp_path, capsys):
    state, calls = tmp_path / "state.json", []
    StageRunner(state, "demo").run([_stage("a", calls), _stage("b", calls, {"x": 1})])
    entry = json.loads(state.read_text())["stages"]["b"]
    assert calls == ["a", "b"] and entry["status"] == "done" and entry["note"] == "b made"
    assert entry["fingerprint"] == fingerprint({"x": 1}) and entry["inputs"] == {"x": 1}
    assert list(entry) == ["fingerprint", "inputs", "status", "note", "seconds", "units", "failed_views"]
    out = capsys.readouterr().out
    assert "\n== [1/2] a\n" in out and "demo: b done: b made" in out and "demo: 2/2 stages, 0s elapsed" in out

    again = StageRunner(state, "demo")
    again.load()
    again.run([_stage("a", calls), _stage("b", calls, {"x": 2})])
    assert calls == ["a", "b", "b"] and again.status == {"a": "skipped", "b": "done"}


def test_a_guarded_output_made_with_other_inputs_is_refused_unless_overwritten(tmp_path):
    state, output, calls = tmp_path / "state.json", tmp_path / "pred", []
    output.mkdir()
    StageRunner(state, "demo").run([_stage("p", calls, {"x": 1}, output=output, guarded=True)])
    refused = StageRunner(state, "demo")
    refused.load()
    with pytest.raises(StageError, match=r"pred was made with another configuration \(changed: x\)"):
        refused.run([_stage("p", calls, {"x": 2}, output=output, guarded=True)])
    (output / "old").write_text("")
    overwrite = StageRunner(state, "demo", overwrite=True)
    overwrite.load()
    overwrite.run([_stage("p", calls, {"x": 2}, output=output, guarded=True)])
    assert calls == ["p", "p"] and not output.exists()  # removed first; this stub writes nothing


def test_a_failed_stage_is_recorded_and_its_dependants_are_not_run(tmp_path, capsys):
    def fail():
        raise StageFailed("no luck")

    calls: list[str] = []
    runner = StageRunner(tmp_path / "state.json", "demo")
    runner.run([Stage("a", "work", 1, dict, fail), _stage("b", calls, depends=("a",)), _stage("c", calls)])
    assert runner.status == {"a": "failed", "b": "not run", "c": "done"} and calls == ["c"]
    assert runner.notes["b"] == "a failed"
    assert "demo: a failed: no luck" in capsys.readouterr().err


def test_then_replaces_the_stages_after_a_finished_one(tmp_path, capsys):
    calls: list[str] = []
    runner = StageRunner(tmp_path / "state.json", "demo")
    runner.run([_stage("first", calls, then=lambda: [_stage("x", calls), _stage("y", calls)]),
                _stage("placeholder", calls)])
    assert calls == ["first", "x", "y"] and "== [3/3] y" in capsys.readouterr().out


def test_an_unreadable_state_file_names_itself(tmp_path):
    (tmp_path / "state.json").write_text("{")
    with pytest.raises(StageError, match="state.json: unreadable .*remove it to start over"):
        StageRunner(tmp_path / "state.json", "demo").load()


def test_commands_print_their_line_and_fail_with_their_error(capsys):
    assert command_line("chore-eval", ["score", "a b"]) == "$ chore-eval score 'a b'"
    assert run_command(lambda program, argv: (1, ""), "tool", ["x"], allow=(1,)) == 1
    with pytest.raises(StageFailed, match="tool: error: bad"):
        run_command(lambda program, argv: (2, "tool: error: bad"), "tool", [])
    assert capsys.readouterr().out == "$ tool x\n$ tool \n"
    status, error = run_console(sys.executable, ["-c", "raise SystemExit(3)"])
    assert status == 3 and error.endswith("exited with status 3")


def test_durations_read_as_progress_lines():
    assert [duration(s) for s in (42.4, 187, 7500)] == ["42s", "3m07s", "2h05m"]


def test_a_runner_that_stops_on_failure_ends_the_run_at_the_failed_stage(tmp_path, capsys):
    def fail():
        raise StageFailed("no luck")

    calls: list[str] = []
    runner = StageRunner(tmp_path / "state.json", "demo", stop_on_failure=True)
    with pytest.raises(StageError, match="^stage a failed: no luck$"):
        runner.run([_stage("first", calls), Stage("a", "work", 1, dict, fail), _stage("c", calls)])
    assert calls == ["first"]
    assert json.loads((tmp_path / "state.json").read_text())["stages"]["a"]["status"] == "failed"
    assert "demo: a failed: no luck" in capsys.readouterr().err


def test_finished_says_what_a_run_skips_and_the_refusal_names_the_redo(tmp_path):
    state, output, calls = tmp_path / "state.json", tmp_path / "data", []
    output.mkdir()
    runner = StageRunner(state, "demo", redo="remove it")
    first = _stage("p", calls, {"x": 1}, output=output, guarded=True)
    assert not runner.finished(first)
    runner.run([first])
    assert runner.finished(first) and not runner.finished(_stage("p", calls, {"x": 2}, output=output))
    with pytest.raises(StageError, match=r"\(changed: x\): remove it$"):
        runner.run([_stage("p", calls, {"x": 2}, output=output, guarded=True)])
    output.rmdir()
    assert not runner.finished(first) and calls == ["p"]


def test_run_console_passes_a_bug_on_when_asked(monkeypatch):
    def broken(argv):
        raise KeyError("bug")

    monkeypatch.setattr("chore_eval.common.stages.console_main", lambda program: broken)
    status, error = run_console("chore-eval", ["x"])
    assert status == 1 and error == "chore-eval: error: KeyError: 'bug'"
    with pytest.raises(KeyError):
        run_console("chore-eval", ["x"], catch=False)


def test_without_options_drops_where_a_command_runs_and_keeps_the_rest():
    argv = ["run", "--workers", "2", "--seed", "0", "--executor", "ray", "--ray-address", "h:1", "x"]
    assert without_options(argv) == ["run", "--seed", "0", "x"]
    assert without_options(argv, ("--seed",)) == ["run", "--workers", "2", "--executor", "ray",
                                                  "--ray-address", "h:1", "x"]
