"""What a machine is: the CPU model and its native bfloat16 instructions, the load, peak memory.

Benchmarks print :func:`machine_line` beside every absolute time (machines differ: AVX-512/AMX Xeons,
AVX2-only EPYCs) and :func:`peak_rss_mib` for memory; ``chore_eval.model.precision`` picks the
network's arithmetic from :func:`native_cpu_bfloat16`.
"""

from __future__ import annotations

import json
import os
import platform
import resource
import subprocess
import sys
from collections.abc import Callable
from pathlib import Path


def cpu_model(cpuinfo: str | Path = "/proc/cpuinfo") -> str:
    """The CPU's model name (``/proc/cpuinfo``; ``platform.processor()`` elsewhere)."""
    try:
        for line in Path(cpuinfo).read_text(errors="replace").splitlines():
            key, _, value = line.partition(":")
            if key.strip() == "model name":
                return value.strip()
    except OSError:
        pass
    return platform.processor() or platform.machine() or "unknown CPU"


#: /proc/cpuinfo flags that mean native bfloat16 arithmetic (dot products in hardware).
NATIVE_BF16_FLAGS = ("amx_bf16", "avx512_bf16")


def cpu_flags(cpuinfo: str | Path = "/proc/cpuinfo") -> frozenset[str] | None:
    """The CPU feature flags of the first processor in ``/proc/cpuinfo``; None where there is none
    (not Linux) or it is unreadable."""
    try:
        text = Path(cpuinfo).read_text(errors="replace")
    except OSError:
        return None
    for line in text.splitlines():
        key, _, value = line.partition(":")
        if key.strip() in ("flags", "Features"):  # x86, ARM
            return frozenset(value.split())
    return None


def native_cpu_bfloat16(flags: frozenset[str] | None = None) -> list[str]:
    """The native bfloat16 instruction sets of this CPU (those of :data:`NATIVE_BF16_FLAGS` it has;
    empty: none). ``flags`` defaults to :func:`cpu_flags`; without /proc/cpuinfo torch's own CPUID
    probe answers (a private API; where a torch build lacks it the CPU counts as having none)."""
    if flags is None:
        flags = cpu_flags()
    if flags is not None:
        return [f for f in NATIVE_BF16_FLAGS if f in flags]
    import torch

    probes = {"amx_bf16": "_is_amx_tile_supported", "avx512_bf16": "_is_avx512_bf16_supported"}
    return [flag for flag, probe in probes.items() if getattr(torch.cpu, probe, lambda: False)()]


#: Environment variables that pick a library's CPU code path (MKL, OpenBLAS, ATen, oneDNN) or its threads.
CODE_PATH_VARIABLES = ("MKL_CBWR", "MKL_ENABLE_INSTRUCTIONS", "MKL_DEBUG_CPU_TYPE", "OPENBLAS_CORETYPE",
                       "OPENBLAS_L2_SIZE", "ATEN_CPU_CAPABILITY", "ONEDNN_MAX_CPU_ISA", "DNNL_MAX_CPU_ISA",
                       "OMP_NUM_THREADS")
#: The /proc/cpuinfo flags that decide the kernels: vector width, bfloat16 and matrix units.
ISA_FLAGS = ("avx2", "fma", "avx512f", "avx512_vnni", "avx512_bf16", "amx_tile", "amx_bf16")


def machine_record() -> dict:
    """What decides this machine's kernels, for a report's ``machine.json``: CPU model, cores, the
    :data:`ISA_FLAGS` it has, torch's build (version, ATen capability, MKL and oneDNN versions), the
    BLAS libraries loaded for numpy/scipy (threadpoolctl: library, version, OpenBLAS core type) and the
    :data:`CODE_PATH_VARIABLES` that are set."""
    import numpy  # noqa: F401  (loads the BLAS that threadpoolctl reports)
    import scipy.linalg  # noqa: F401
    import torch
    from threadpoolctl import threadpool_info

    from chore_eval.common.parallel import default_workers

    flags = cpu_flags() or frozenset()
    build = [line.strip(" -") for line in torch.__config__.show().splitlines()
             if "Math Kernel Library" in line or "MKL-DNN" in line]
    blas = [{"library": Path(info["filepath"]).name, "api": info.get("internal_api"),
             "version": info.get("version"), "core": info.get("architecture"),
             "threading": info.get("threading_layer")}
            for info in threadpool_info() if info.get("user_api") == "blas"]
    return {
        "cpu": cpu_model(),
        "cores": default_workers(),
        "instruction_sets": [f for f in ISA_FLAGS if f in flags],
        "torch": {"version": torch.__version__, "cpu_capability": torch.backends.cpu.get_cpu_capability(),
                  "blas": "MKL" if torch.backends.mkl.is_available() else "other", "libraries": build},
        "numpy_scipy_blas": blas,
        "environment": {k: os.environ[k] for k in CODE_PATH_VARIABLES if k in os.environ},
        "python": platform.python_version(),
    }


def machine_line() -> str:
    """``CPU <model>, <n> cores, torch <capability>, native bf16: <flags>, load average <x>``."""
    from chore_eval.common.parallel import default_workers

    parts = [f"CPU {cpu_model()}", f"{default_workers()} cores"]
    torch = sys.modules.get("torch")
    if torch is not None:
        parts.append(f"torch {torch.backends.cpu.get_cpu_capability()}")
    parts.append(f"native bf16: {', '.join(native_cpu_bfloat16()) or 'none'}")
    try:
        parts.append(f"load average {os.getloadavg()[0]:.1f}")
    except OSError:
        pass
    return ", ".join(parts)


def peak_rss_mib(children: bool = False) -> float:
    """Peak resident memory in MiB of this process, or (``children``) of the largest waited-for child
    process (a pool worker, once the pool has shut down)."""
    who = resource.RUSAGE_CHILDREN if children else resource.RUSAGE_SELF
    peak = resource.getrusage(who).ru_maxrss
    return peak / (1024 * 1024) if sys.platform == "darwin" else peak / 1024  # bytes on macOS, KiB on Linux


def fresh_process_records(argv_for: Callable[[int], list[str]], counts: tuple[int, ...]) -> list[dict]:
    """Run ``argv_for(count)`` (a command line that prints a JSON record as its last line, e.g. a
    benchmark's own memory run) in a fresh process for each of ``counts``; their records, in order."""
    records = []
    for count in counts:
        out = subprocess.run(argv_for(count), check=True, capture_output=True, text=True).stdout
        records.append(json.loads(out.strip().splitlines()[-1]))
    return records
