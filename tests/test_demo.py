"""``python -m chore_eval.demo``: its output stays out of the committed reference, its last lines compare
with it, and the kernel pins apply only where the CPU can take them."""

from __future__ import annotations

import shutil

import pandas as pd
import pytest

from chore_eval import demo
from chore_eval.reports.reference_check import TABLES


def test_kernel_pins_need_the_cpu_flags_and_yield_to_the_users_setting():
    haswell = frozenset({"avx2", "fma", "sse4_2"})
    assert demo.pinned_kernels(haswell, {}) == {"OPENBLAS_CORETYPE": "Haswell"}
    assert demo.pinned_kernels(haswell, {"OPENBLAS_CORETYPE": "SkylakeX"}) == {}
    assert demo.pinned_kernels(frozenset({"sse4_2", "avx"}), {}) == {}
    assert demo.pinned_kernels(None, {}) == {}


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
