"""``--precision auto``: bfloat16 only on hardware with native bfloat16, the same rule everywhere."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch

import chore_eval.model.precision as precision_module
from chore_eval.cli.train import main as train_main
from chore_eval.common.machine import cpu_flags, cpu_model, native_cpu_bfloat16, peak_rss_mib
from chore_eval.model.config import paper_config, tiny_config
from chore_eval.model.data import network_tensor
from chore_eval.model.network import ChoreNet
from chore_eval.model.precision import choose_precision, precision_autocast
from chore_eval.model.predictor import ChorePredictor
from tests.fixtures.model_items import make_item, micro_config

AMX = frozenset({"avx2", "avx512f", "avx512_bf16", "amx_tile", "amx_bf16"})
AVX2 = frozenset({"sse4_2", "avx", "avx2", "fma"})


def test_auto_picks_bfloat16_only_on_a_cpu_with_native_bfloat16() -> None:
    native = choose_precision("auto", "cpu", flags=AMX)
    assert native.precision == "bfloat16" and native.requested == "auto"
    assert "amx_bf16" in native.reason and "avx512_bf16" in native.reason
    cooper_lake = choose_precision("auto", "cpu", flags=frozenset({"avx512f", "avx512_bf16"}))
    assert cooper_lake.precision == "bfloat16" and "amx" not in cooper_lake.reason
    avx2 = choose_precision("auto", "cpu", flags=AVX2)
    assert avx2.precision == "float32" and "no native bfloat16" in avx2.reason
    assert avx2.to_dict() == {"requested": "auto", "precision": "float32", "reason": avx2.reason}
    assert avx2.describe().startswith("precision float32 (auto: ")


def test_auto_falls_back_to_float32_without_onednn(monkeypatch) -> None:
    monkeypatch.setattr(torch.backends.mkldnn, "is_available", lambda: False)
    choice = choose_precision("auto", "cpu", flags=AMX)
    assert choice.precision == "float32" and "oneDNN" in choice.reason


@pytest.mark.parametrize(("native", "expected"), [(True, "bfloat16"), (False, "float32")])
def test_auto_on_a_gpu_follows_its_native_bfloat16(monkeypatch, native, expected) -> None:
    monkeypatch.setattr(torch.cuda, "is_bf16_supported", lambda including_emulation=True: native)
    monkeypatch.setattr(torch.cuda, "get_device_name", lambda device=None: "Test GPU")
    monkeypatch.setattr(torch.cuda, "get_device_capability", lambda device=None: (8, 0) if native else (7, 5))
    choice = choose_precision("auto", "cuda", flags=AVX2)  # the CPU's flags do not matter on a GPU
    assert choice.precision == expected and "Test GPU" in choice.reason


def test_explicit_precisions_are_kept_and_unknown_ones_refused() -> None:
    assert choose_precision("float32", "cpu", flags=AMX).reason == "requested"
    assert choose_precision("bfloat16", "cpu", flags=AMX).reason == "requested"
    forced = choose_precision("bfloat16", "cpu", flags=AVX2)
    assert forced.precision == "bfloat16" and forced.reason.startswith("requested, although")
    assert choose_precision("auto", "meta").precision == "float32"
    with pytest.raises(ValueError, match="unknown precision 'float16'"):
        choose_precision("float16")
    with pytest.raises(ValueError, match="not resolved"):
        precision_autocast("auto", "cpu")
    assert precision_autocast("bfloat16", "cpu").fast_dtype == torch.bfloat16


def test_cpu_flags_come_from_cpuinfo(tmp_path, monkeypatch) -> None:
    x86 = tmp_path / "x86"
    x86.write_text("processor\t: 0\nmodel name\t: Test Xeon\nflags\t\t: fpu avx2 amx_bf16\n\nflags : other\n")
    assert cpu_flags(x86) == {"fpu", "avx2", "amx_bf16"}
    assert cpu_model(x86) == "Test Xeon"
    arm = tmp_path / "arm"
    arm.write_text("processor\t: 0\nFeatures\t: fp asimd bf16\n")
    assert cpu_flags(arm) == {"fp", "asimd", "bf16"}
    assert native_cpu_bfloat16(cpu_flags(arm)) == []  # ARM's bf16 is not measured: float32
    assert cpu_flags(tmp_path / "missing") is None
    # Without /proc/cpuinfo torch's CPUID probes answer.
    monkeypatch.setattr("chore_eval.common.machine.cpu_flags", lambda: None)
    monkeypatch.setattr(torch.cpu, "_is_amx_tile_supported", lambda: False, raising=False)
    monkeypatch.setattr(torch.cpu, "_is_avx512_bf16_supported", lambda: True, raising=False)
    assert native_cpu_bfloat16() == ["avx512_bf16"]
    assert peak_rss_mib() > 10


def test_this_machines_choice_matches_its_cpuinfo() -> None:
    found = native_cpu_bfloat16()
    assert choose_precision("auto", "cpu").precision == ("bfloat16" if found else "float32")


def test_tiny_trains_in_auto_and_paper_in_float32() -> None:
    assert tiny_config().train.precision == "auto"
    assert paper_config().train.precision == "float32"  # the release's arithmetic


@pytest.mark.parametrize(("flags", "expected"), [(["amx_bf16"], "bfloat16"), ([], "float32")])
def test_chore_train_records_the_choice_and_its_reason(
    micro_prep, tmp_path, capsys, monkeypatch, flags, expected
) -> None:
    monkeypatch.setattr(precision_module, "native_cpu_bfloat16", lambda flags_=None: flags)
    cfg_path = tmp_path / "micro.json"
    cfg_path.write_text(json.dumps(micro_config(log_every=100, val_every=100, precision="auto").to_dict()))
    run = tmp_path / "run"
    args = [str(micro_prep), "-o", str(run), "--config", str(cfg_path), "--steps", "1", "--no-progress"]
    assert train_main([*args, "--device", "cpu", "--batch", "1", "--points", "64"]) == 0
    assert f"precision {expected} (auto: " in capsys.readouterr().err
    settings = json.loads((run / "config.json").read_text())
    assert settings["config"]["train"]["precision"] == expected  # resolved: a resume keeps it
    assert settings["precision"]["requested"] == "auto" and settings["precision"]["precision"] == expected
    assert settings["precision"]["reason"] == choose_precision("auto", "cpu").reason


def test_predictor_follows_the_rule_and_float32_is_unchanged(monkeypatch) -> None:
    torch.manual_seed(0)
    cfg = micro_config()
    model = ChoreNet(cfg.model)
    monkeypatch.setattr(precision_module, "native_cpu_bfloat16", lambda flags=None: [])
    assert ChorePredictor(model, cfg).precision.precision == "float32"
    monkeypatch.setattr(precision_module, "native_cpu_bfloat16", lambda flags=None: ["avx512_bf16"])
    fast = ChorePredictor(model, cfg)
    assert fast.precision.precision == "bfloat16"
    exact = ChorePredictor(model, cfg, precision="float32")
    item = make_item(np.random.default_rng(1), resolution=64)
    points = torch.as_tensor(item["points"][:200])
    a = exact.query(exact.encode(item["image"], item["K"], item["crop"]), points)
    with torch.no_grad():
        image = network_tensor(item["image"], 64)[None]
        reference = model.query(
            model.encode(image),
            points[None].float(),
            torch.as_tensor(item["K"], dtype=torch.float32)[None],
            torch.as_tensor(item["crop"], dtype=torch.float32)[None],
            stacks="last",
            mask_outside=True,
        )[0]
    assert torch.equal(a.udf_human, reference.udf[0, :, 0])
    b = fast.query(fast.encode(item["image"], item["K"], item["crop"]), points)
    assert b.udf_human.dtype == torch.float32  # the output layers stay float32
    assert not torch.equal(a.udf_human, b.udf_human)  # bfloat16 really ran
    assert torch.allclose(a.udf_human, b.udf_human, atol=0.05)
