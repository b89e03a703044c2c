"""Training-step throughput of the CHORE network for the ``tiny`` and ``paper`` configurations.

One step = forward over every stack, the full loss, backward and an Adam update, on random inputs of
the configuration's shape (crop resolution, points per image, batch), so data loading is excluded, in
the configuration's precision resolved for this CPU (``tiny``: ``auto``, bfloat16 autocast on CPUs
with AMX / AVX-512 BF16, float32 elsewhere; the choice and its reason are printed). References, in the
same process: the same step with one torch thread (what the default thread count buys; on a shared
machine it can be below 1: OpenMP threads competing for busy cores) and the same step in the other
arithmetic (bfloat16 / float32: what bfloat16 costs or buys on this CPU). With CUDA present the GPU is
timed too and its ratio to the CPU step printed.

  python benchmarks/bench_train.py [--configs tiny paper] [--steps 5] [--paper-batch 1]
"""

from __future__ import annotations

import argparse
import time

import torch

from chore_eval.common.machine import machine_line
from chore_eval.geometry.camera import kinect_color_intrinsics
from chore_eval.model.config import ChoreConfig, named_config
from chore_eval.model.network import ChoreNet
from chore_eval.model.precision import choose_precision, precision_autocast
from chore_eval.model.training_losses import Targets, chore_loss


def make_batch(config: ChoreConfig, batch: int, device: torch.device) -> tuple:
    g = torch.Generator().manual_seed(0)
    R, N = config.model.resolution, config.train.points_per_image
    image = torch.rand(batch, 5, R, R, generator=g)
    points = torch.randn(batch, N, 3, generator=g) * 0.3 + torch.tensor([0.0, 0.0, 2.2])
    K = torch.as_tensor(kinect_color_intrinsics(), dtype=torch.float32).expand(batch, 3, 3)
    crop = torch.tensor([[1018.0, 779.0, 1200.0]]).expand(batch, 3)
    targets = Targets(
        udf=torch.rand(batch, N, 2, generator=g) * 0.2,
        parts=torch.randint(0, 14, (batch, N), generator=g),
        rotation=torch.randn(batch, 9, generator=g),
        body_center=torch.tensor([0.0, 0.0, 2.2]).expand(batch, 3),
        object_offset=torch.randn(batch, 3, generator=g) * 0.3,
    )
    return (image.to(device), points.to(device), K.to(device), crop.to(device)), targets.to(device)


def steps_per_second(config: ChoreConfig, batch: int, steps: int, device: torch.device) -> float:
    torch.manual_seed(0)
    model = ChoreNet(config.model).to(device)
    optimizer = torch.optim.Adam(model.parameters(), lr=config.train.lr)
    inputs, targets = make_batch(config, batch, device)

    def step() -> None:
        with precision_autocast(config.train.precision, device):
            outputs = model(*inputs)
        loss, _ = chore_loss(outputs, targets, config.loss)
        optimizer.zero_grad(set_to_none=True)
        loss.backward()
        optimizer.step()

    step()  # warm-up (allocations, kernel selection)
    if device.type == "cuda":
        torch.cuda.synchronize()
    start = time.perf_counter()
    for _ in range(steps):
        step()
    if device.type == "cuda":
        torch.cuda.synchronize()
    return steps / (time.perf_counter() - start)


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--configs", nargs="+", default=["tiny", "paper"], help="configurations to time")
    parser.add_argument("--steps", type=int, default=5, help="timed steps per measurement (default 5)")
    parser.add_argument("--paper-batch", type=int, default=1, help="batch for the paper config (default 1)")
    parser.add_argument("--paper-steps", type=int, default=2, help="timed steps for paper (default 2)")
    args = parser.parse_args()
    default_threads = torch.get_num_threads()
    print(f"torch {torch.__version__}, default threads {default_threads}; {machine_line()}")
    for name in args.configs:
        config = named_config(name)
        batch = args.paper_batch if name == "paper" else config.train.batch_size
        steps = args.paper_steps if name == "paper" else args.steps
        shape = (
            f"{config.model.resolution}², {config.model.num_stacks} stacks × {config.model.channels} ch, "
            f"{config.train.points_per_image} points, batch {batch}"
        )
        torch.set_num_threads(default_threads)
        cpu = torch.device("cpu")
        choice = choose_precision(config.train.precision, cpu)
        print(f"{name:6s} {choice.describe()}")
        config = config.replace(train={"precision": choice.precision})
        fast = steps_per_second(config, batch, steps, cpu)
        torch.set_num_threads(1)
        ref = steps_per_second(config, batch, steps, cpu)
        torch.set_num_threads(default_threads)
        print(
            f"{name:6s} ({shape}, {choice.precision}): CPU {fast:.3f} steps/s "
            f"({fast * batch:.2f} items/s) with {default_threads} threads; 1 thread {ref:.3f} steps/s; "
            f"ratio {fast / ref:.2f}x"
        )
        other = "float32" if choice.precision == "bfloat16" else "bfloat16"
        alt = steps_per_second(config.replace(train={"precision": other}), batch, steps, cpu)
        bf16, f32 = (fast, alt) if other == "float32" else (alt, fast)
        print(
            f"{name:6s} {other}: CPU {alt:.3f} steps/s with {default_threads} threads; "
            f"bfloat16 / float32 speed {bf16 / f32:.2f}x"
        )
        if torch.cuda.is_available():
            gpu = steps_per_second(config, batch, max(steps, 10), torch.device("cuda"))
            print(
                f"{name:6s} GPU {torch.cuda.get_device_name()}: {gpu:.2f} steps/s; "
                f"ratio to CPU {gpu / fast:.1f}x"
            )


if __name__ == "__main__":
    main()
