"""Every command gives one line for an output folder that cannot be written, and refuses an output
folder equal to or inside the dataset it reads."""

from __future__ import annotations

import pytest

from chore_eval.cli.eval import main as eval_main
from chore_eval.cli.synth import main as synth_main
from chore_eval.cli.train import main as train_main
from preprocessing.cli import main as prep_main
from tests.fixtures.behave_tree import write_small_behave_tree


@pytest.fixture(scope="module")
def tree(tmp_path_factory):
    return write_small_behave_tree(tmp_path_factory.mktemp("gt") / "behave")


def _commands(tree, tmp_path, out):
    score = tmp_path / "score"
    score.mkdir(exist_ok=True)
    return {
        "chore-prep": (prep_main, [str(tree), "-o", str(out)]),
        "chore-synth": (synth_main, [str(out), "--sequences", "1", "--frames", "1"]),
        "chore-train": (train_main, [str(tmp_path), "-o", str(out)]),
        "run": (eval_main, ["run", "--method", "mocap", str(tree), "-o", str(out)]),
        "score": (eval_main, ["score", str(tmp_path), "--gt", str(tree), "-o", str(out)]),
        "report": (eval_main, ["report", str(score), "-o", str(out)]),
        "render": (eval_main, ["render", str(tmp_path), "-o", str(out)]),
        "export-demo-layout": (eval_main, ["export-demo-layout", str(tree), "-o", str(out)]),
        "ablation": (eval_main, ["--ablation", str(tree), "-o", str(out)]),
    }


@pytest.mark.parametrize("command", ["chore-prep", "chore-synth", "chore-train", "run", "score", "report",
                                     "render", "export-demo-layout", "ablation"])
def test_an_output_folder_that_cannot_be_written_is_one_line(tree, tmp_path, capsys, command):
    blocker = tmp_path / "a-file"
    blocker.write_text("not a folder")
    out = blocker / "out"
    main, argv = _commands(tree, tmp_path, out)[command]
    capsys.readouterr()
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "error:" in err and str(out) in err and "is a file" in err, err
    assert "Traceback" not in err


@pytest.mark.parametrize("command", ["chore-prep", "run", "score", "export-demo-layout", "ablation"])
@pytest.mark.parametrize("inside", [False, True])
def test_an_output_folder_in_the_behave_root_is_refused(tree, tmp_path, capsys, command, inside):
    out = tree / "sequences" / "out" if inside else tree
    main, argv = _commands(tree, tmp_path, out)[command]
    capsys.readouterr()
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and ("is inside" if inside else f"{tree} is the BEHAVE root") in err, err
    assert not (tree / "sequences" / "out").exists()


def test_an_output_folder_among_the_photos_is_refused(tmp_path, capsys):
    photos = tmp_path / "photos"
    (photos / "a").mkdir(parents=True)
    (photos / "a" / "k1.color.jpg").write_bytes(b"")
    capsys.readouterr()
    assert eval_main(["run", "--method", "naive", "--images", str(photos), "--object", "boxmedium",
                      "-o", str(photos / "pred")]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "is inside the photo folder (--images)" in err
