"""``chore-prep --dry-run``: the inventory of usable items and the reasons for skipped ones."""

from __future__ import annotations

import json
import os
import pickle
import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest

import preprocessing.inventory as inventory_module
from preprocessing.cli import main
from preprocessing.inventory import build_inventory, format_table
from tests.fixtures.behave_tree import HANDWRITTEN_SEQUENCE

SEQ_A, SEQ_B = "Date01_Sub01_boxsmall", "Date03_Sub06_monitor"


class _Payload:
    def __init__(self, func, *args):
        self.func, self.args = func, args

    def __reduce__(self):
        return self.func, self.args


def _dry_run_json(capsys: pytest.CaptureFixture, *args: str) -> dict:
    assert main([*args, "--dry-run", "--json"]) == 0
    return json.loads(capsys.readouterr().out)  # stdout is exactly one JSON document


def test_clean_tree_inventory_shape(behave_tree_writer: Path, capsys: pytest.CaptureFixture) -> None:
    doc = _dry_run_json(capsys, str(behave_tree_writer))
    assert set(doc) == {"root", "sequences", "totals"}
    assert doc["root"] == str(behave_tree_writer.resolve())
    assert doc["totals"] == {"sequences": 2, "frames": 6, "items": 24, "skipped": 0}
    first = doc["sequences"][0]
    assert first == {"name": SEQ_A, "object": "boxsmall", "gender": "male", "split": "train",
                     "kinects": [0, 1, 2, 3], "frames": 3, "items": 12, "skipped": []}
    assert doc["sequences"][1]["split"] == "test"


def _fit_pickle(path: Path, **changes) -> None:
    data = pickle.loads(path.read_bytes())
    data.update(changes)
    path.write_bytes(pickle.dumps(data))


def test_broken_tree_reasons(behave_tree_writer: Path, capsys: pytest.CaptureFixture, tmp_path: Path) -> None:
    seqs = behave_tree_writer / "sequences"
    a1, a2, a3 = (seqs / SEQ_A / f for f in ("t0001.000", "t0002.000", "t0003.500"))
    b1, b2, b3 = (seqs / SEQ_B / f for f in ("t0001.000", "t0002.000", "t0003.500"))
    (a2 / "k2.color.jpg").unlink()
    (a1 / "k1.person_mask.jpg").write_bytes(b"GIF89a not a jpeg")
    (a1 / "k3.obj_rend_mask.jpg").write_bytes(b"")
    pkl = a3 / "person" / "fit02" / "person_fit.pkl"
    pkl.write_bytes(pkl.read_bytes()[:40])
    _fit_pickle(b1 / "monitor" / "fit01" / "monitor_fit.pkl", trans=np.array([0.0, np.nan, 2.0]))
    _fit_pickle(b2 / "person" / "fit02" / "person_fit.pkl", betas=np.zeros(9))
    sentinel = tmp_path / "payload-ran"
    (b3 / "monitor" / "fit01" / "monitor_fit.pkl").write_bytes(
        pickle.dumps({"angle": np.zeros(3), "trans": _Payload(os.system, f"touch {sentinel}")}))
    (b3 / "person" / "fit02" / "person_fit.ply").unlink()
    (behave_tree_writer / "calibs" / "Date03" / "config" / "3" / "config.json").unlink()

    doc = _dry_run_json(capsys, str(behave_tree_writer))
    assert not sentinel.exists()  # the malicious pickle was refused before anything ran
    skipped = {(s["name"], e["frame"], e["kinect"]): e["reason"]
               for s in doc["sequences"] for e in s["skipped"]}
    assert skipped[(SEQ_A, "t0002.000", 2)] == "missing k2.color.jpg"
    assert skipped[(SEQ_A, "t0001.000", 1)] == "unreadable k1.person_mask.jpg: no JPEG or PNG signature"
    assert skipped[(SEQ_A, "t0001.000", 3)] == "empty k3.obj_rend_mask.jpg"
    assert skipped[(SEQ_A, "t0003.500", None)].startswith("unreadable person/fit02/person_fit.pkl")
    assert skipped[(SEQ_B, "t0001.000", None)] == (
        "non-finite monitor/fit01/monitor_fit.pkl: 'trans' holds NaN or inf")
    assert skipped[(SEQ_B, "t0002.000", None)] == (
        "wrong shape person/fit02/person_fit.pkl: 'betas' has shape (9,), expected (10,)")
    reason_b3 = skipped[(SEQ_B, "t0003.500", None)]
    assert "refused pickle monitor/fit01/monitor_fit.pkl: it names the global posix.system" in reason_b3
    assert "missing person/fit02/person_fit.ply" in reason_b3  # several problems, one entry
    # Kinect 3 has no Date03 extrinsics: every remaining view 3 of the Date03 sequence is skipped.
    assert doc["sequences"][1]["skipped"][0] == {"frame": "t0001.000", "kinect": None,
                                                 "reason": skipped[(SEQ_B, "t0001.000", None)]}
    assert len(doc["sequences"][1]["skipped"]) == 3  # all three frames lost their fits
    assert doc["sequences"][0]["items"] == 12 - 3 - 4  # three bad views, one frame of four views
    assert doc["totals"] == {"sequences": 2, "frames": 6, "items": 5, "skipped": 7}


def test_missing_calibration_skips_the_view(behave_tree_writer: Path) -> None:
    (behave_tree_writer / "calibs" / "Date03" / "config" / "3" / "config.json").unlink()
    calib = behave_tree_writer / "calibs" / "intrinsics" / "0" / "calibration.json"
    data = json.loads(calib.read_text())
    data["color"]["fx"] = "wide"
    calib.write_text(json.dumps(data))
    doc = build_inventory(behave_tree_writer, progress=False)
    seq_a, seq_b = doc["sequences"]
    assert {(e["frame"], e["kinect"]) for e in seq_b["skipped"]} == {
        (f, k) for f in ("t0001.000", "t0002.000", "t0003.500") for k in (0, 3)}
    reasons = {e["kinect"]: e["reason"] for e in seq_b["skipped"]}
    assert reasons[3] == "missing calibs/Date03/config/3/config.json"
    assert reasons[0] == "bad content calibs/intrinsics/0/calibration.json: color.'fx' is not numeric"
    assert seq_a["items"] == 9 and seq_b["items"] == 6  # intrinsics are shared by both dates


def test_kinects_default_and_filters(behave_tree_handwritten: Path, behave_tree_writer: Path,
                                     capsys: pytest.CaptureFixture) -> None:
    doc = _dry_run_json(capsys, str(behave_tree_handwritten))
    [seq] = doc["sequences"]
    assert (seq["name"], seq["kinects"]) == (HANDWRITTEN_SEQUENCE, [0, 1, 2])
    assert (seq["split"], seq["gender"]) == (None, "female")
    assert seq["items"] == 6  # k0 uses the old obj_mask.jpg name
    doc = _dry_run_json(capsys, str(behave_tree_handwritten), "--kinects", "0,1,2,3")
    assert doc["sequences"][0]["kinects"] == [0, 1, 2]  # view 3 is not in this sequence
    assert _dry_run_json(capsys, str(behave_tree_handwritten), "--split", "train")["totals"]["sequences"] == 0
    doc = _dry_run_json(capsys, str(behave_tree_writer), "--split", "test", "--kinects", "1,3")
    assert [s["name"] for s in doc["sequences"]] == [SEQ_B]
    assert doc["sequences"][0]["kinects"] == [1, 3] and doc["totals"]["items"] == 6
    for frame in ("t0010.000", "t0010.533"):
        (behave_tree_handwritten / "sequences" / HANDWRITTEN_SEQUENCE / frame / "k0.obj_mask.jpg").unlink()
    doc = _dry_run_json(capsys, str(behave_tree_handwritten))
    assert [e["reason"] for e in doc["sequences"][0]["skipped"]] == ["missing k0.obj_rend_mask.jpg"] * 2


def test_unreadable_info_json_skips_every_frame(behave_tree_handwritten: Path) -> None:
    (behave_tree_handwritten / "sequences" / HANDWRITTEN_SEQUENCE / "info.json").write_text("[1, 2")
    doc = build_inventory(behave_tree_handwritten, progress=False)
    [seq] = doc["sequences"]
    assert seq["items"] == 0 and [e["kinect"] for e in seq["skipped"]] == [None, None]
    assert seq["skipped"][0]["reason"].startswith(
        f"unreadable sequences/{HANDWRITTEN_SEQUENCE}/info.json: invalid JSON")


def test_dry_run_does_not_decode_images(behave_tree_writer: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    def refuse(*args, **kwargs):
        raise AssertionError("the dry run decoded an image")

    monkeypatch.setattr(cv2, "imdecode", refuse)
    monkeypatch.setattr(cv2, "imread", refuse)
    assert build_inventory(behave_tree_writer, progress=False)["totals"]["items"] == 24


def test_parallel_scan_matches_serial(behave_tree_writer: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    (behave_tree_writer / "sequences" / SEQ_B / "t0002.000" / "k0.color.jpg").unlink()
    serial = build_inventory(behave_tree_writer, workers=1, progress=False)
    monkeypatch.setattr(inventory_module, "PARALLEL_MIN_FRAMES", 0)
    monkeypatch.setattr(inventory_module, "FRAMES_PER_TASK", 2)
    assert build_inventory(behave_tree_writer, workers=2, progress=False) == serial
    assert serial["totals"]["skipped"] == 1


def test_table_output(behave_tree_writer: Path, capsys: pytest.CaptureFixture) -> None:
    (behave_tree_writer / "sequences" / SEQ_A / "t0002.000" / "k0.person_mask.jpg").unlink()
    assert main([str(behave_tree_writer), "--dry-run"]) == 0
    out = capsys.readouterr().out
    assert SEQ_A in out and SEQ_B in out
    assert "total: 2 sequences, 6 frames, 23 usable items, 1 skipped" in out
    assert "t0002.000 k0: missing k0.person_mask.jpg" in out
    table = format_table(build_inventory(behave_tree_writer, progress=False), max_reasons=0)
    assert "... and 1 more" in table


def test_bad_input_exits_2_with_one_line(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    for argv in ([str(tmp_path), "--dry-run"], [str(tmp_path)]):  # without -o: the default folder, same check
        assert main(argv) == 2
        err = capsys.readouterr().err
        assert err.strip().count("\n") == 0 and "not a BEHAVE root" in err and str(tmp_path) in err
    for argv in ([str(tmp_path), "--json"], [str(tmp_path), "--dry-run", "--kinects", "a,b"],
                 [str(tmp_path), "--dry-run", "--split", "val"], [str(tmp_path), "-o", "x", "--z0", "-1"]):
        with pytest.raises(SystemExit) as info:
            main(argv)
        assert info.value.code == 2
        err = capsys.readouterr().err
        assert err.strip().count("\n") == 0 and "error:" in err, argv


@pytest.mark.slow
def test_console_script_exit_status(tmp_path: Path, behave_tree_handwritten: Path) -> None:
    script = Path(sys.executable).with_name("chore-prep")
    command = [str(script)] if script.exists() else [sys.executable, "-m", "preprocessing.cli"]
    bad = subprocess.run([*command, str(tmp_path / "nowhere"), "--dry-run"], capture_output=True, text=True)
    assert bad.returncode == 2 and "Traceback" not in bad.stderr and bad.stdout == ""
    good = subprocess.run([*command, str(behave_tree_handwritten), "--dry-run", "--json"],
                          capture_output=True, text=True)
    assert good.returncode == 0 and json.loads(good.stdout)["totals"]["items"] == 6


def test_full_run_is_delegated(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    import preprocessing.pipeline
    from chore_eval.common.parallel import ExecutionOptions
    from chore_eval.model.variants import VARIANTS

    seen = {}

    def prepare_dataset(root, out, config, **options):
        seen.update(root=root, out=out, config=config, **options)
        return preprocessing.pipeline.PrepSummary(done=3)

    monkeypatch.setattr(preprocessing.pipeline, "prepare_dataset", prepare_dataset)
    argv = [str(tmp_path), "-o", str(tmp_path / "out"), "--variant", "all", "--points", "10,20,30",
            "--kinects", "3,1", "--workers", "2", "--seed", "7", "--z0", "2.5", "--resolution", "256",
            "--overwrite", "--split", "test"]
    assert main(argv) == 0
    config = seen["config"]
    assert config.variants == VARIANTS and config.queries.counts == (10, 20, 30)
    assert seen["kinects"] == [1, 3]
    assert seen["execution"] == ExecutionOptions(workers=2)
    assert (config.seed, config.z0, config.resolution) == (7, 2.5, 256)
    assert seen["overwrite"] and seen["split"] == "test" and seen["out"] == str(tmp_path / "out")


def test_fit_mesh_header_is_checked(behave_tree_handwritten: Path) -> None:
    frame = behave_tree_handwritten / "sequences" / HANDWRITTEN_SEQUENCE / "t0010.000"
    (frame / "person" / "fit02" / "person_fit.ply").write_bytes(b"solid stl, not ply")
    [seq] = build_inventory(behave_tree_handwritten, progress=False)["sequences"]
    assert seq["skipped"] == [{"frame": "t0010.000", "kinect": None,
                               "reason": "unreadable person/fit02/person_fit.ply: no PLY header"}]
    assert seq["items"] == 3
