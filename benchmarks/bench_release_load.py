"""Load a release fixture (``benchmarks/make_release_fixture.py``) through the public loader and compare
it with the release's recorded outputs: load time and max |toolkit − release| per head and stack.

    python benchmarks/bench_release_load.py /scratch/full [--repeats 3] [-o result.json]

Times are wall seconds of ``model_from_checkpoint`` (read with ``weights_only=True``, rename, strict
load) for the DDP ``.tar`` and for the experiment-folder layout around it, best of ``--repeats``.
"""

from __future__ import annotations

import argparse
import json
import platform
import shutil
import subprocess
import tempfile
import time
from pathlib import Path

import numpy as np
import torch

from chore_eval.model.checkpoint import model_from_checkpoint
from chore_eval.model.decoders import ALL_HEADS


def _cpu() -> str:
    out = subprocess.run(["lscpu"], capture_output=True, text=True).stdout
    names = [line.split(":", 1)[1].strip() for line in out.splitlines() if line.startswith("Model name")]
    return names[0] if names else platform.processor()


def _timed_load(source: Path, repeats: int):
    best, loaded = float("inf"), None
    for _ in range(repeats):
        start = time.perf_counter()
        loaded = model_from_checkpoint(source)
        best = min(best, time.perf_counter() - start)
    return best, loaded


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("fixture", type=Path)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("-o", "--output", type=Path)
    args = parser.parse_args(argv)
    torch.set_num_threads(1)
    data = np.load(args.fixture / "outputs.npz")
    info = json.loads((args.fixture / "fixture.json").read_text())
    result = {"fixture": info, "cpu": _cpu(), "torch": torch.__version__, "threads": 1, "load_seconds": {}}
    with tempfile.TemporaryDirectory() as tmp:
        experiment = Path(tmp) / "chore-release"
        (experiment / "checkpoints").mkdir(parents=True)
        name = info["checkpoint_name"]
        shutil.copyfile(args.fixture / "release_ddp.tar", experiment / "checkpoints" / name)
        shutil.copyfile(args.fixture / "val_min=1.npy", experiment / "val_min=1.npy")
        for label, source in (("tar", args.fixture / "release_ddp.tar"), ("experiment folder", experiment)):
            seconds, (model, _) = _timed_load(source, args.repeats)
            result["load_seconds"][label] = round(seconds, 3)
    image = torch.from_numpy(data["image"]).float()[None] / 255
    with torch.no_grad():
        fields = model.query(model.encode(image), torch.from_numpy(data["points"])[None],
                             torch.from_numpy(data["K"]).float()[None],
                             torch.from_numpy(data["crop"]).float()[None], mask_outside=True)
    result["max_abs_difference"] = {
        head: [float(np.abs(getattr(f, head)[0].numpy() - data[f"stack{s}_{head}"]).max())
               for s, f in enumerate(fields)] for head in ALL_HEADS}
    text = json.dumps(result, indent=2)
    if args.output:
        args.output.write_text(text + "\n")
    print(text)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
