"""Which arithmetic the network runs in: one rule for training, the predictor and the fitter.

``auto`` picks bfloat16 only where the hardware does it natively: a CPU with AMX or AVX-512 BF16
instructions (``amx_bf16`` / ``avx512_bf16``; Intel Sapphire Rapids and later, Cooper Lake, AMD Zen 4),
or a CUDA GPU with native bfloat16 (compute capability 8.0 and up). Everywhere else it picks float32:
on an AVX2-only CPU (most laptops, older EPYCs) oneDNN emulates bfloat16, which makes a training step
several times slower than float32, while native bfloat16 is faster than float32
(reports/training/README.md, "bfloat16 against float32").

Under bfloat16 the network's convolutions and the decoders' hidden layers run under ``torch.autocast``;
the decoders' input and output layers, the losses and the weights stay float32
(``chore_eval.model.decoders.PointMLP``).
"""

from __future__ import annotations

import sys
from dataclasses import asdict, dataclass

import torch

from chore_eval.common.machine import native_cpu_bfloat16
from chore_eval.model.config import ARITHMETICS, PRECISIONS


@dataclass(frozen=True)
class PrecisionChoice:
    """What was asked (``auto``, ``float32``, ``bfloat16``), what runs (``float32``/``bfloat16``), why."""

    requested: str
    precision: str
    reason: str

    def to_dict(self) -> dict[str, str]:
        return asdict(self)

    def describe(self) -> str:
        """One line for a log: ``precision bfloat16 (auto: ...)``."""
        return f"precision {self.precision} ({self.requested}: {self.reason})"


def _cuda_choice(device: torch.device) -> tuple[str, str]:
    name = torch.cuda.get_device_name(device)
    major, minor = torch.cuda.get_device_capability(device)
    if torch.cuda.is_bf16_supported(including_emulation=False):
        return "bfloat16", f"GPU {name} (compute capability {major}.{minor}) has native bfloat16"
    return "float32", f"GPU {name} (compute capability {major}.{minor}) has no native bfloat16"


def choose_precision(
    requested: str = "auto", device: str | torch.device = "cpu", *, flags: frozenset[str] | None = None
) -> PrecisionChoice:
    """Resolve ``auto`` (or check an explicit precision) for ``device``.

    ``flags``: the CPU's feature flags (default: read from the machine); tests pass their own.
    Raises ValueError for an unknown precision.
    """
    if requested not in PRECISIONS:
        raise ValueError(f"unknown precision {requested!r}; choose one of {list(PRECISIONS)}")
    device = torch.device(device)
    if device.type == "cuda":
        native, why = _cuda_choice(device)
    elif device.type == "cpu":
        found = native_cpu_bfloat16(flags)
        if not found:
            native, why = "float32", "this CPU has no native bfloat16 (no amx_bf16/avx512_bf16), where " \
                "bfloat16 was measured 10x slower than float32"
        elif not torch.backends.mkldnn.is_available():
            native, why = "float32", "this torch build has no oneDNN, which bfloat16 on the CPU needs"
        else:
            native, why = "bfloat16", f"this CPU has native bfloat16 ({', '.join(found)})"
    else:
        native, why = "float32", f"bfloat16 is not measured on {device.type} devices"
    if requested == "auto":
        return PrecisionChoice("auto", native, why)
    if requested == native or requested == "float32":
        return PrecisionChoice(requested, requested, "requested")
    return PrecisionChoice(requested, requested, f"requested, although {why}")


def precision_autocast(precision: str, device: str | torch.device) -> torch.autocast:
    """The autocast context of a forward pass in a resolved precision (off for float32)."""
    if precision not in ARITHMETICS:
        raise ValueError(f"precision {precision!r} is not resolved; pass it through choose_precision")
    device = torch.device(device)
    return torch.autocast(device.type, dtype=torch.bfloat16, enabled=precision == "bfloat16")


def announce(choice: PrecisionChoice) -> None:
    """Print the choice and its reason on stderr (a command's log)."""
    print(choice.describe(), file=sys.stderr)
