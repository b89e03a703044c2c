"""PIFu-style stacked hourglass image encoder.

(B, 5, R, R) crop → a 7×7 stride-2 stem (GroupNorm, ReLU) whose output is the detached skip feature
(B, stem, R/2, R/2), then residual conv blocks to 128 and ``channels`` features at R/4, then
``num_stacks`` hourglasses, each emitting a (B, channels, R/4, R/4) map (intermediate supervision).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch
import torch.nn.functional as F
from torch import nn

from chore_eval.model.config import ModelConfig


def group_norm(channels: int) -> nn.GroupNorm:
    """GroupNorm with up to 32 groups that divide ``channels``."""
    return nn.GroupNorm(math.gcd(32, channels), channels)


class ConvBlock(nn.Module):
    """Pre-activation residual block: three 3×3 convs of out/2, out/4, out/4 channels, concatenated."""

    def __init__(self, in_channels: int, out_channels: int):
        super().__init__()
        half, quarter = out_channels // 2, out_channels // 4
        self.norm1, self.conv1 = group_norm(in_channels), nn.Conv2d(in_channels, half, 3, 1, 1, bias=False)
        self.norm2, self.conv2 = group_norm(half), nn.Conv2d(half, quarter, 3, 1, 1, bias=False)
        self.norm3 = group_norm(quarter)
        self.conv3 = nn.Conv2d(quarter, out_channels - half - quarter, 3, 1, 1, bias=False)
        self.shortcut: nn.Module = nn.Identity()
        if in_channels != out_channels:
            self.shortcut = nn.Sequential(
                group_norm(in_channels), nn.ReLU(), nn.Conv2d(in_channels, out_channels, 1, bias=False)
            )

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        a = self.conv1(F.relu(self.norm1(x)))
        b = self.conv2(F.relu(self.norm2(a)))
        c = self.conv3(F.relu(self.norm3(b)))
        return torch.cat([a, b, c], dim=1) + self.shortcut(x)


class Hourglass(nn.Module):
    """Recursive hourglass of ``depth`` levels at constant width: average-pool down, ``F.interpolate``
    up with ``upsample`` (``ModelConfig.hourglass_upsample``) and ``align_corners``."""

    def __init__(self, depth: int, channels: int, upsample: str = "bilinear", align_corners: bool = False):
        super().__init__()
        self.upsample, self.align_corners = upsample, align_corners
        self.skip = ConvBlock(channels, channels)
        self.down = ConvBlock(channels, channels)
        self.inner: nn.Module
        if depth > 1:
            self.inner = Hourglass(depth - 1, channels, upsample, align_corners)
        else:
            self.inner = ConvBlock(channels, channels)
        self.up = ConvBlock(channels, channels)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        low = self.up(self.inner(self.down(F.avg_pool2d(x, 2, stride=2))))
        up = F.interpolate(low, size=x.shape[-2:], mode=self.upsample, align_corners=self.align_corners)
        return self.skip(x) + up


@dataclass
class EncodedImage:
    """Encoder output: one (B, C, R/4, R/4) map per stack and the detached (B, S, R/2, R/2) skip map."""

    stacks: list[torch.Tensor]
    skip: torch.Tensor


class StackedHourglass(nn.Module):
    """The CHORE/PIFu image filter."""

    def __init__(self, config: ModelConfig):
        super().__init__()
        if config.resolution % (4 * 2**config.hourglass_depth):
            raise ValueError(
                f"resolution {config.resolution} must be divisible by {4 * 2**config.hourglass_depth}"
            )
        c, s, m = config.channels, config.stem_channels, config.mid_channels
        self.stem = nn.Sequential(nn.Conv2d(config.input_channels, s, 7, 2, 3), group_norm(s), nn.ReLU())
        self.block1 = ConvBlock(s, m)
        self.block2 = ConvBlock(m, m)
        self.block3 = ConvBlock(m, c)
        self.hourglasses = nn.ModuleList(
            Hourglass(config.hourglass_depth, c, config.hourglass_upsample, config.hourglass_align_corners)
            for _ in range(config.num_stacks)
        )
        self.tails = nn.ModuleList(
            nn.Sequential(ConvBlock(c, c), nn.Conv2d(c, c, 1), group_norm(c), nn.ReLU())
            for _ in range(config.num_stacks)
        )
        self.heads = nn.ModuleList(nn.Conv2d(c, c, 1) for _ in range(config.num_stacks))
        # Feed each stack's features and head output back into the next stack's input (PIFu's bl/al).
        self.merge_features = nn.ModuleList(nn.Conv2d(c, c, 1) for _ in range(config.num_stacks - 1))
        self.merge_heads = nn.ModuleList(nn.Conv2d(c, c, 1) for _ in range(config.num_stacks - 1))

    def forward(self, image: torch.Tensor) -> EncodedImage:
        """``image`` (B, 5, R, R) float in [0, 1]."""
        stem = self.stem(image)
        x = self.block1(stem)
        x = F.avg_pool2d(x, 2, stride=2)
        x = self.block3(self.block2(x))
        outputs = []
        for i, (hourglass, tail, head) in enumerate(
            zip(self.hourglasses, self.tails, self.heads, strict=True)
        ):
            features = tail(hourglass(x))
            out = head(features)
            outputs.append(out)
            if i < len(self.merge_features):
                x = x + self.merge_features[i](features) + self.merge_heads[i](out)
        return EncodedImage(stacks=outputs, skip=stem.detach())
