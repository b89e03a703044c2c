"""The CHORE network: stacked-hourglass encoder + pixel-aligned point decoders.

Per query point (camera frame, metres) and stack: project into the crop, bilinearly sample the stack
map and the skip map, append (x, y, z − z0), and decode UDFs (human, object), 14 part logits, a 3×3
rotation and the body centre + object offset (all in the item's camera frame, metres).
"""

from __future__ import annotations

from collections.abc import Collection
from dataclasses import dataclass

import torch
from torch import nn

from chore_eval.model.config import ModelConfig
from chore_eval.model.decoders import ChoreDecoders
from chore_eval.model.encoder import EncodedImage, StackedHourglass
from chore_eval.model.pixel_features import crop_grid, sample_features


@dataclass
class FieldOutput:
    """Decoded fields for (B, N) points of one stack.

    udf (B, N, 2) metres [human, object]; parts (B, N, 14) logits; rotation (B, N, 9) row-major 3×3;
    centers (B, N, 6) = body centre xyz and object offset xyz (metres); inside (B, N) bool. A head left
    out of a query's ``heads`` is None.
    """

    udf: torch.Tensor | None
    parts: torch.Tensor | None
    rotation: torch.Tensor | None
    centers: torch.Tensor | None
    inside: torch.Tensor


class ChoreNet(nn.Module):
    """The network; ``encode`` once per image, ``query`` for any points."""

    def __init__(self, config: ModelConfig):
        super().__init__()
        self.config = config
        self.encoder = StackedHourglass(config)
        self.decoders = ChoreDecoders(config)

    def encode(self, image: torch.Tensor) -> EncodedImage:
        """(B, 5, R, R) float image in [0, 1] → per-stack maps and the skip map."""
        expected = (self.config.input_channels, self.config.resolution, self.config.resolution)
        if image.ndim != 4 or tuple(image.shape[1:]) != expected:
            raise ValueError(
                f"expected image of shape (B, {', '.join(map(str, expected))}), got {tuple(image.shape)}"
            )
        return self.encoder(image)

    def query(
        self,
        encoded: EncodedImage,
        points: torch.Tensor,
        K: torch.Tensor,
        crop: torch.Tensor,
        stacks: str = "all",
        mask_outside: bool = False,
        heads: Collection[str] | None = None,
    ) -> list[FieldOutput]:
        """Fields at (B, N, 3) points for every stack (``stacks="all"``) or only the last (``"last"``).

        ``K`` (B, 3, 3) intrinsics of the original image, ``crop`` (B, 3) [cx, cy, side] pixels.
        ``mask_outside`` sets the UDFs of points projecting outside the crop to ``outside_udf``
        (inference); training leaves the raw predictions and sets the targets instead. ``heads``
        (default all) names the decoders to evaluate (``"udf"``, ``"parts"``, ``"rotation"``,
        ``"centers"``); the others are None in the output and cost nothing.
        """
        cfg = self.config
        grid, inside = crop_grid(points, K.to(points.dtype), crop.to(points.dtype), cfg.projection, cfg.z0)
        aligned = cfg.sample_align_corners
        skip = sample_features(encoded.skip, grid, aligned)
        offset = points.new_tensor([0.0, 0.0, cfg.z0])
        coords = points - offset
        maps = encoded.stacks if stacks == "all" else encoded.stacks[-1:]
        outputs = []
        for stack_map in maps:
            features = torch.cat([sample_features(stack_map, grid, aligned), skip, coords], dim=-1)
            out = self.decoders(features, heads)
            udf = out.get("udf")
            if mask_outside and udf is not None:
                udf = torch.where(inside[..., None], udf, torch.full_like(udf, cfg.outside_udf))
            outputs.append(
                FieldOutput(
                    udf=udf,
                    parts=out.get("parts"),
                    rotation=out.get("rotation"),
                    centers=out.get("centers"),
                    inside=inside,
                )
            )
        return outputs

    def forward(
        self, image: torch.Tensor, points: torch.Tensor, K: torch.Tensor, crop: torch.Tensor
    ) -> list[FieldOutput]:
        """Encode and query every stack (training)."""
        return self.query(self.encode(image), points, K, crop)
