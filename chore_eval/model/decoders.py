"""The four point decoders: MLPs from a point feature to UDFs, part logits, rotation and centres."""

from __future__ import annotations

from collections.abc import Collection

import torch
from torch import nn

from chore_eval.body.skeleton import NUM_PARTS
from chore_eval.model.config import ModelConfig

#: Output sizes of the release's four decoders: UDF human/object, the part logits, a 3×3 rotation, body
#: centre + object offset.
HEAD_SIZES = {"udf": 2, "parts": NUM_PARTS, "rotation": 9, "centers": 6}
#: Every head, in the order the decoders hold them.
ALL_HEADS: tuple[str, ...] = tuple(HEAD_SIZES)


def check_heads(heads: Collection[str]) -> tuple[str, ...]:
    """The requested head names in :data:`ALL_HEADS` order; ValueError for an unknown name."""
    unknown = set(heads) - set(HEAD_SIZES)
    if unknown:
        raise ValueError(f"unknown decoder heads {sorted(unknown)}; choose from {', '.join(ALL_HEADS)}")
    return tuple(name for name in ALL_HEADS if name in heads)


class PointMLP(nn.Module):
    """in → hidden… → out with ReLU between layers and no output activation, on (..., in) features.

    Under autocast (``TrainConfig.precision = "bfloat16"``) only the hidden layers run in bfloat16: the
    input layer reads metre coordinates and the output layer writes metre values (the body centre sits
    near z = 2.2 m, where a bfloat16 step is 1.6 cm), so both stay in float32.
    """

    def __init__(self, in_features: int, hidden: tuple[int, ...], out_features: int):
        super().__init__()
        if not hidden:
            raise ValueError("PointMLP needs at least one hidden layer")
        self.input = nn.Linear(in_features, hidden[0])
        self.hidden = nn.ModuleList(nn.Linear(a, b) for a, b in zip(hidden[:-1], hidden[1:], strict=True))
        self.output = nn.Linear(hidden[-1], out_features)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        with torch.autocast(x.device.type, enabled=False):
            h = torch.relu(self.input(x.float()))
        for layer in self.hidden:
            h = torch.relu(layer(h))
        with torch.autocast(x.device.type, enabled=False):
            return self.output(h.float())


class ChoreDecoders(nn.Module):
    """All four heads; ``forward`` maps (B, N, F) point features to a dict of (B, N, size) outputs."""

    def __init__(self, config: ModelConfig):
        super().__init__()
        sizes = dict(HEAD_SIZES, parts=config.num_parts)
        self.heads = nn.ModuleDict(
            {
                name: PointMLP(config.point_feature_size, config.decoder_hidden, size)
                for name, size in sizes.items()
            }
        )
        # The body centre sits near depth z0 (depth-aware items): start its z output there rather than
        # at 0, so the first steps are not spent learning a constant of 2.2 m.
        with torch.no_grad():
            self.heads["centers"].output.bias[2] += config.z0

    def forward(
        self, features: torch.Tensor, heads: Collection[str] | None = None
    ) -> dict[str, torch.Tensor]:
        """The outputs of ``heads`` (default all four; see :data:`HEAD_SIZES`): a head not asked for
        is not evaluated and not in the dict."""
        names = self.heads.keys() if heads is None else check_heads(heads)
        return {name: self.heads[name](features) for name in names}
