"""Make the release-weights test fixture by running the CHORE release's own code.

    python benchmarks/make_release_fixture.py /path/to/CHORE -o tests/data/release_fixture
    python benchmarks/make_release_fixture.py /path/to/CHORE -o /scratch/full --full

``/path/to/CHORE`` is a clone of github:xiexh20/CHORE (non-commercial licence: it is run here, never
copied into the toolkit, and the toolkit's tests never import it). The script builds the release's
network ``CHORE(opt)`` from the clone's ``config/chore-release.json``, by default *reduced* so the
files are small (``--stacks`` hourglass stacks, every width divided by ``--divisor``; ``--full``: the
release's 5 stacks at full width, about 73 MB), fills every tensor with seeded random values, wraps it
in DistributedDataParallel as the release's ``train_launch.py`` does (one gloo process), and saves it
with the release trainer's own ``Trainer.save_checkpoint`` and ``Trainer.update_vmin_file``; the
release's ``Generator.load_checkpoint`` must read it back identically. It then records the release's
outputs (every head, every stack) at a few hundred points for one fixed image.

Written to the output folder:
  ``release_ddp.tar``    the trainer's file (``module.`` names)
  ``release_plain.tar``  the same weights without the prefixes (a run without DDP)
  ``val_min=1.npy``      the trainer's record naming ``checkpoint_0h:0m:1s_1.tar``
  ``outputs.npz``        ``image`` (5, 512, 512) uint8 (the network reads /255), ``points`` (N, 3),
                         ``K`` (3, 3) and ``crop`` [cx, cy, side] (the release's camera and crop), and
                         ``stack{s}_{udf,parts,rotation,centers}`` (N, 2/14/9/6), the release's outputs
  ``fixture.json``       how it was made

A reduced network divides every width of the release's encoder (64, 128, 256) by ``--divisor``, its
GroupNorms use gcd(32, width) groups (the toolkit's rule; the release's 32 at full width) and its
decoders have ``--hidden`` units, by substituting width-scaled subclasses of ``nn.Conv2d``,
``nn.Conv1d`` and ``nn.GroupNorm`` while the release's classes are constructed; its forward pass is
the release's code, untouched.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import math
import shutil
import subprocess
import sys
import tempfile
import types
from argparse import Namespace
from pathlib import Path

import numpy as np
import torch
import torch.distributed as dist
from torch import nn

CHECKPOINT_NAME = "checkpoint_0h:0m:1s_1.tar"  # what Trainer.save_checkpoint names training_time 1
FEATURE_SIZE = 256 + 3 + 256 // 4  # the release's first decoder layer input (model/chore.py)


def _stub_plotting_modules() -> None:
    """The release's model package imports skimage (marching cubes) and its trainer tensorboard, which
    the forward pass and the checkpoint functions never use; stand in for them when not installed."""
    try:
        import skimage  # noqa: F401
    except ImportError:
        skimage = types.ModuleType("skimage")
        skimage.measure = types.ModuleType("skimage.measure")
        sys.modules.update({"skimage": skimage, "skimage.measure": skimage.measure})
    try:
        import torch.utils.tensorboard  # noqa: F401
    except ImportError:
        board = types.ModuleType("torch.utils.tensorboard")
        board.SummaryWriter = object
        sys.modules["torch.utils.tensorboard"] = board


@contextlib.contextmanager
def _reduced_layers(divisor: int, input_channels: int):
    """While active, ``nn.Conv2d``/``nn.Conv1d``/``nn.GroupNorm`` built by the release's code have their
    widths divided by ``divisor`` (the 5 input channels and the decoders' own sizes are kept)."""
    conv2d, conv1d, group_norm = nn.Conv2d, nn.Conv1d, nn.GroupNorm

    def width(c: int) -> int:
        return c if c == input_channels else c // divisor

    class Conv2d(conv2d):
        def __init__(self, cin, cout, *args, **kwargs):
            super().__init__(width(cin), width(cout), *args, **kwargs)

    class Conv1d(conv1d):
        def __init__(self, cin, cout, *args, **kwargs):
            if cin == FEATURE_SIZE:
                cin = 256 // divisor + 3 + 64 // divisor
            super().__init__(cin, cout, *args, **kwargs)

    class GroupNorm(group_norm):
        def __init__(self, groups, channels, *args, **kwargs):
            channels = width(channels)
            super().__init__(math.gcd(groups, channels), channels, *args, **kwargs)

    if divisor == 1:
        yield
        return
    nn.Conv2d, nn.Conv1d, nn.GroupNorm = Conv2d, Conv1d, GroupNorm
    try:
        yield
    finally:
        nn.Conv2d, nn.Conv1d, nn.GroupNorm = conv2d, conv1d, group_norm


def build_release_network(clone: Path, stacks: int, divisor: int, hidden: int) -> tuple[nn.Module, Namespace]:
    """``model.CHORE`` of the clone, from its chore-release.json, on the CPU (see the module docstring)."""
    opt = Namespace(**json.loads((clone / "config" / "chore-release.json").read_text()))
    opt.gpu_id, opt.num_stack = "cpu", stacks
    from model.chore import CHORE

    cuda = nn.Module.cuda
    nn.Module.cuda = lambda self, *args, **kwargs: self  # its loss modules call .cuda(rank)
    try:
        with _reduced_layers(divisor, input_channels=5):
            model = CHORE(opt, hidden_dim=hidden)
    finally:
        nn.Module.cuda = cuda
    return model, opt


def randomise(model: nn.Module, seed: int) -> None:
    """Seeded random values in every tensor (shared ones once): convolution weights N(0, 1/fan_in),
    norm scales 1 + N(0, 0.2²), every bias N(0, 0.1²)."""
    generator = torch.Generator().manual_seed(seed)
    with torch.no_grad():
        for name, p in model.named_parameters():
            noise = torch.randn(p.shape, generator=generator)
            if p.ndim > 1:
                p.copy_(noise / math.sqrt(p[0].numel()))
            elif name.endswith("weight"):
                p.copy_(1 + 0.2 * noise)
            else:
                p.copy_(0.1 * noise)


def fixed_image(size: int = 512) -> np.ndarray:
    """(5, size, size) uint8: RGB with the background removed, person mask and object mask (soft edges),
    smooth so that it compresses; CHORE's RGBM3 input layout."""
    v, u = np.mgrid[0:size, 0:size] / size
    person = np.clip((0.2 - np.hypot((u - 0.45) / 0.7, (v - 0.5) / 1.6)) * 60, 0, 1)
    obj = np.clip((0.12 - np.maximum(np.abs(u - 0.7), np.abs(v - 0.62))) * 60, 0, 1)
    body = np.maximum(person, obj)
    rgb = [0.5 + 0.5 * np.sin(6 * u + 2 * k) * np.cos(5 * v - k) for k in range(3)]
    layers = [c * body for c in rgb] + [person, obj]
    return np.round(np.stack(layers) * 255).astype(np.uint8)


def query_points(camera, crop_center: np.ndarray, count: int, seed: int) -> np.ndarray:
    """(count, 3) float32 camera-frame points (metres) at depths 1.6–2.8 m whose pixels cover the crop
    and a margin of a tenth of it on every side (so some fall outside), a tenth near the crop's edges."""
    rng = np.random.default_rng(seed)
    side = camera.crop_size
    a = rng.uniform(-0.1, 1.1, size=(count, 2))
    edge = rng.random(count) < 0.1
    a[edge] = np.where(rng.random((edge.sum(), 2)) < 0.5, 0.0, 1.0) + rng.normal(0, 0.01, (edge.sum(), 2))
    uv = crop_center - side / 2 + a * side
    z = rng.uniform(1.6, 2.8, size=count)
    x = (uv[:, 0] - camera.cx_px) * z / camera.fx_px
    y = (uv[:, 1] - camera.cy_px) * z / camera.fy_px
    return np.stack([x, y, z], axis=1).astype(np.float32)


def release_outputs(model: nn.Module, image: np.ndarray, points: np.ndarray,
                    crop_center: np.ndarray) -> dict[str, np.ndarray]:
    """The release's outputs of every stack (``model.train()`` keeps them all; the network has no
    dropout or batch norm, so train and eval compute the same)."""
    model.train()
    with torch.no_grad():
        model.filter(torch.from_numpy(image[None]).float() / 255)
        model.query(torch.from_numpy(points[None]), crop_center=torch.from_numpy(crop_center[None]).float())
    out = {}
    for s, (df, pca, parts, centers) in enumerate(model.intermediate_preds_list):
        out[f"stack{s}_udf"] = df[0].T.numpy()
        out[f"stack{s}_rotation"] = pca[0].reshape(9, -1).T.numpy()
        out[f"stack{s}_parts"] = parts[0].T.numpy()
        out[f"stack{s}_centers"] = centers[0].T.numpy()
    return out


def save_as_the_trainer(model: nn.Module, work: Path) -> tuple[Path, Path]:
    """Wrap ``model`` in DDP (one gloo process), save it with the release's ``Trainer.save_checkpoint``
    and ``update_vmin_file`` under ``work``; (checkpoint, val_min file)."""
    from trainer.trainer import Trainer

    dist.init_process_group("gloo", init_method=f"file://{work / 'store'}", rank=0, world_size=1)
    try:
        ddp = nn.parallel.DistributedDataParallel(model)
        saver = Namespace(model=ddp, optimizer=torch.optim.Adam(ddp.parameters(), lr=1e-3),
                          checkpoint_path=f"{work}/checkpoints/", exp_path=f"{work}/",
                          multi_gpus=True, rank=0)
        (work / "checkpoints").mkdir(parents=True)
        name = Trainer.save_checkpoint(saver, 1, 1)
        Trainer.update_vmin_file(saver, name, 1, 0.5)
    finally:
        dist.destroy_process_group()
    return work / "checkpoints" / name, work / "val_min=1.npy"


def check_generator_reads_it(make_model, checkpoint: Path, reference: nn.Module) -> None:
    """The release's ``Generator.load_checkpoint`` reads the file back into a fresh network identically."""
    from recon.generator import Generator

    reader = Namespace(model=make_model(), checkpoint_path=f"{checkpoint.parent}/", multi_gpus=True)
    Generator.load_checkpoint(reader, checkpoint.name)
    for (name, a), b in zip(reader.model.state_dict().items(), reference.state_dict().values(), strict=True):
        if not torch.equal(a, b):
            raise SystemExit(f"the release's Generator read {name} differently")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("clone", type=Path, help="a clone (work tree) of github:xiexh20/CHORE")
    parser.add_argument("-o", "--output", type=Path, required=True)
    parser.add_argument("--full", action="store_true", help="the release's full network (5 stacks, ~73 MB)")
    parser.add_argument("--stacks", type=int, default=2)
    parser.add_argument("--divisor", type=int, default=16, help="reduced widths: 64/d, 128/d, 256/d")
    parser.add_argument("--hidden", type=int, default=16, help="reduced decoders' hidden units")
    parser.add_argument("--points", type=int, default=300)
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args(argv)
    stacks, divisor, hidden = (5, 1, 128) if args.full else (args.stacks, args.divisor, args.hidden)
    clone = args.clone.resolve()
    sys.path.insert(0, str(clone))
    _stub_plotting_modules()
    torch.set_num_threads(1)

    def make_model() -> nn.Module:
        return build_release_network(clone, stacks, divisor, hidden)[0]

    model = make_model()
    randomise(model, args.seed)
    camera = model.camera
    crop_center = np.array([1010.0, 770.0])
    image, points = fixed_image(), query_points(camera, crop_center, args.points, args.seed)
    outputs = release_outputs(model, image, points, crop_center)

    args.output.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory() as tmp:
        checkpoint, val_min = save_as_the_trainer(model, Path(tmp))
        check_generator_reads_it(make_model, checkpoint, model)
        shutil.copyfile(checkpoint, args.output / "release_ddp.tar")
        shutil.copyfile(val_min, args.output / val_min.name)
        state = torch.load(checkpoint, map_location="cpu", weights_only=True)
    plain = {k.removeprefix("module."): v for k, v in state["model_state_dict"].items()}
    torch.save({**state, "model_state_dict": plain}, args.output / "release_plain.tar")
    K = np.array([[camera.fx_px, 0, camera.cx_px], [0, camera.fy_px, camera.cy_px], [0, 0, 1]])
    np.savez_compressed(args.output / "outputs.npz", image=image, points=points, K=K,
                        crop=np.array([*crop_center, camera.crop_size], dtype=np.float64), **outputs)
    commit = subprocess.run(["git", "-C", str(clone), "rev-parse", "HEAD"], capture_output=True,
                            text=True).stdout.strip()
    info = {"release_commit": commit, "full": args.full, "stacks": stacks, "divisor": divisor,
            "hidden": hidden, "points": args.points, "seed": args.seed, "torch": torch.__version__,
            "tensors": len(state["model_state_dict"]),
            "values": sum(v.numel() for v in state["model_state_dict"].values()),
            "checkpoint_name": CHECKPOINT_NAME}
    (args.output / "fixture.json").write_text(json.dumps(info, indent=2) + "\n")
    print(json.dumps(info))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
