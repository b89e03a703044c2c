"""chore-body info / build-free: output, user files, one-line errors with exit status 2."""

from __future__ import annotations

import json

import numpy as np
import pytest

from chore_eval.cli.body import main
from tests.fixtures.body_files import random_model_arrays, write_official_pkl


def test_info_free_json(capsys):
    assert main(["info", "--json"]) == 0
    records = [json.loads(line) for line in capsys.readouterr().out.splitlines()]
    assert [r["gender"] for r in records] == ["neutral", "male", "female"]
    for r in records:
        assert r["joints"] == 52 and r["betas"] == 10 and r["vertices"] > 10_000
        low, high = r["height_m_beta0_-2_to_+2"]
        assert low < r["height_m_mean_shape"] < high
        assert r["pose_correctives"] is False


def test_info_check_on_user_smplh_file(tmp_path, capsys):
    write_official_pkl(tmp_path / "SMPLH_male.pkl", random_model_arrays(np.random.default_rng(0)))
    assert (
        main(["info", "--model", "smplh", "--gender", "male", "--model-dir", str(tmp_path), "--check"]) == 0
    )
    out = capsys.readouterr().out
    assert "SMPLH_male.pkl" in out
    assert "check skinning_row_sum_error" in out and "pose_correctives: True" in out


def test_missing_user_files_exit_2_with_one_line(tmp_path, capsys):
    assert main(["info", "--model", "smplh", "--model-dir", str(tmp_path)]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("chore-body: error:") and "\n" not in err
    assert "smplh_neutral.pkl" in err


def test_build_free_rejects_too_few_samples(tmp_path, capsys):
    assert main(["build-free", str(tmp_path / "out"), "--samples", "5"]) == 2
    assert "--samples" in capsys.readouterr().err
    assert not (tmp_path / "out").exists()


def test_help_lists_every_option(capsys):
    with pytest.raises(SystemExit) as info:
        main(["build-free", "--help"])
    assert info.value.code == 0
    out = capsys.readouterr().out
    assert "--seed" in out and "--samples" in out
