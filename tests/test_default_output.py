"""chore-prep without -o: the default output folder beside the dataset, or in the working directory."""

from pathlib import Path

import pytest

from chore_eval.common import paths
from preprocessing import cli
from preprocessing.manifest import read_manifest

ARGS = ["--kinects", "1", "--points", "20,20,20", "--resolution", "16", "--workers", "1", "--split", "test"]


def test_default_output_is_beside_the_dataset(behave_tree_writer, capsys):
    assert cli.main([str(behave_tree_writer), *ARGS]) in (0, 1)  # capsule bodies: items may fail
    out = behave_tree_writer.parent / f"{behave_tree_writer.name}-chore-prep"
    assert f"writing the items to {out}" in capsys.readouterr().err
    rows = read_manifest(out / "manifest.csv")
    assert rows and {r["sequence"] for r in rows} == {"Date03_Sub06_monitor"}
    assert paths.default_output(behave_tree_writer, cli.DEFAULT_OUT_SUFFIX) == out  # reused when it exists


def test_read_only_dataset_folder_writes_to_the_working_directory(behave_tree_writer, tmp_path,
                                                                  monkeypatch, capsys):
    dataset_parent = behave_tree_writer.parent.resolve()
    monkeypatch.setattr(paths, "writable", lambda folder: Path(folder).resolve() != dataset_parent)
    here = tmp_path / "cwd"
    here.mkdir()
    monkeypatch.chdir(here)
    assert cli.main([str(behave_tree_writer), *ARGS]) in (0, 1)
    out = here / f"{behave_tree_writer.name}-chore-prep"
    assert (out / "manifest.csv").is_file()
    assert f"writing the items to {out.resolve()}" in capsys.readouterr().err
    assert not (dataset_parent / f"{behave_tree_writer.name}-chore-prep").exists()


def test_nowhere_writable_and_not_a_root_are_one_line_errors(behave_tree_writer, tmp_path, monkeypatch,
                                                             capsys):
    assert cli.main([str(tmp_path / "nowhere")]) == 2
    err = capsys.readouterr().err
    assert "not a BEHAVE root" in err and err.count("\n") == 1
    assert not (tmp_path / "nowhere-chore-prep").exists()
    monkeypatch.setattr(paths, "writable", lambda folder: False)
    assert cli.main([str(behave_tree_writer), *ARGS]) == 2
    assert "pass -o OUT" in capsys.readouterr().err


@pytest.mark.parametrize("name", ["behave", "my data"])
def test_default_name(tmp_path, name):
    root = tmp_path / name
    root.mkdir()
    assert paths.default_output(root, "-x") == tmp_path.resolve() / f"{name}-x"
