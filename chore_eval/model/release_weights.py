"""The CHORE release's network weights (``experiments/chore-release/checkpoints/*.tar`` of
``chore-pretrained.zip``) in the toolkit's names: a pure function over a state dict, and the
configuration that computes what the release's network computes with them.

The release's network is the toolkit's ``paper`` :class:`~chore_eval.model.network.ChoreNet` under other
names (``docs/official-weights.md`` has the table):

- encoder ``image_filter.``: ``conv1``/``bn1`` are the stem's conv and norm; the residual blocks
  ``conv2``/``conv3``/``conv4`` are ``block1``/``block2``/``block3``, inside which ``bnK`` is ``normK`` and
  ``downsample.{0,2}`` is ``shortcut.{0,2}``; hourglass ``m{s}``'s level-L blocks ``b1_L``/``b2_L``/``b3_L``
  are ``skip``/``down``/``up`` of ``hourglasses.{s}`` with ``.inner`` repeated (depth − L) times, and
  ``b2_plus_1`` is the innermost block; ``top_m_{s}``, ``conv_last{s}``, ``bn_end{s}`` are
  ``tails.{s}.0/1/2``; ``l{s}``, ``bl{s}``, ``al{s}`` are ``heads.{s}``, ``merge_features.{s}``,
  ``merge_heads.{s}``;
- decoders ``df``, ``part_predictor``, ``pca_predictor``, ``center_predictor`` are the heads ``udf``,
  ``parts``, ``rotation``, ``centers``; their Conv1d(k=1) layers ``.0``, ``.2``, …, ``.2n`` are ``input``,
  ``hidden.0`` … and ``output``, with weights (out, in, 1) stored as Linear (out, in); the first layer's
  input columns are [stack feature, xyz, skip] in the release and [stack feature, skip, xyz] here;
- every release residual block also holds a ``bn4`` norm (weight and bias): in blocks whose input and
  output widths differ it is the same module as ``downsample.0`` (saved twice), elsewhere it is built
  but never used. They are dropped after checking they are exactly those (86 tensors in the paper
  network: 43 blocks).

The release computes with the same weights differently from the toolkit's defaults: its hourglasses
upsample bicubically with ``align_corners=True`` and it reads point features with
``grid_sample(align_corners=True)``; :func:`release_config` sets both. Everything else of the network is
the release's ``config/chore-release.json``: 512² input crops, ``z_0`` 2.2 m, crop side 1200 px of the
2048-px colour image (``chore_eval.model.crop.CROP_SIDE_AT_2048``), the depth-aware variant and the PCA
rotation target.
"""

from __future__ import annotations

import re
from collections.abc import Mapping

import torch

from chore_eval.model.config import RELEASE_WEIGHTS_FORMAT, ChoreConfig, LossConfig, ModelConfig, TrainConfig
from chore_eval.model.variants import DEFAULT_Z0, DEPTH_AWARE

#: The release's variant (its items are depth-aware scaled) and rotation target.
RELEASE_VARIANT = DEPTH_AWARE
RELEASE_ROTATION_TARGET = "pca"
#: ``net_img_size`` of the release's configuration (pixels).
RELEASE_RESOLUTION = 512
#: The prefix DistributedDataParallel puts before every name of the release trainer's files.
DDP_PREFIX = "module."

_DECODERS = {"df": "udf", "part_predictor": "parts", "pca_predictor": "rotation",
             "center_predictor": "centers"}
_STEM = {"conv1": "stem.0", "bn1": "stem.1"}
_BLOCKS = {"conv2": "block1", "conv3": "block2", "conv4": "block3"}
_TAIL = {"top_m_": "0", "conv_last": "1", "bn_end": "2"}
_STACK_MODULES = {"l": "heads", "bl": "merge_features", "al": "merge_heads"}
_IN_BLOCK = {"bn1": "norm1", "bn2": "norm2", "bn3": "norm3", "conv1": "conv1", "conv2": "conv2",
             "conv3": "conv3", "downsample.0": "shortcut.0", "downsample.2": "shortcut.2"}
_LEVEL = re.compile(r"^(b1|b2|b3)_(\d+)\.(.+)$")
_STACK = re.compile(r"^(top_m_|conv_last|bn_end|l|bl|al|m)(\d+)\.(.+)$")


class ReleaseWeightsError(ValueError):
    """A state dict that is not laid out as the release's network; the message says what it holds."""


def strip_ddp_prefix(state: Mapping[str, torch.Tensor]) -> dict[str, torch.Tensor]:
    """``state`` with the DistributedDataParallel ``module.`` prefix removed where every name has it."""
    if state and all(k.startswith(DDP_PREFIX) for k in state):
        return {k[len(DDP_PREFIX):]: v for k, v in state.items()}
    return dict(state)


def is_release_state(state: Mapping[str, object]) -> bool:
    """Whether a model state dict (prefixes stripped) has the release's names (its stem conv)."""
    return "image_filter.conv1.weight" in state


def _block_inner(rest: str) -> str:
    """A name inside a residual block (``conv1.weight``, ``downsample.0.bias``) in the toolkit's names."""
    for release, toolkit in _IN_BLOCK.items():
        if rest.startswith(release + "."):
            return toolkit + rest[len(release):]
    return rest


def _hourglass_name(stack: str, rest: str, depth: int) -> str | None:
    """``m{stack}.<rest>`` in the toolkit's names, or None when ``rest`` is not an hourglass block."""
    base = f"encoder.hourglasses.{stack}"
    if rest.startswith("b2_plus_1."):
        return f"{base}{'.inner' * depth}.{_block_inner(rest[len('b2_plus_1.'):])}"
    match = _LEVEL.match(rest)
    if match is None or not 1 <= int(match.group(2)) <= depth:
        return None
    role = {"b1": "skip", "b2": "down", "b3": "up"}[match.group(1)]
    return f"{base}{'.inner' * (depth - int(match.group(2)))}.{role}.{_block_inner(match.group(3))}"


def _encoder_name(name: str, depth: int) -> str | None:
    """An ``image_filter.`` name (without the prefix) in the toolkit's names, None if unknown."""
    head, _, rest = name.partition(".")
    if head in _STEM:
        return f"encoder.{_STEM[head]}.{rest}"
    if head in _BLOCKS:
        return f"encoder.{_BLOCKS[head]}.{_block_inner(rest)}"
    match = _STACK.match(name)
    if match is None:
        return None
    kind, stack, rest = match.groups()
    if kind == "m":
        return _hourglass_name(stack, rest, depth)
    if kind == "top_m_":
        return f"encoder.tails.{stack}.0.{_block_inner(rest)}"
    if kind in _TAIL:
        return f"encoder.tails.{stack}.{_TAIL[kind]}.{rest}"
    return f"encoder.{_STACK_MODULES[kind]}.{stack}.{rest}"


def _decoder_layers(state: Mapping[str, torch.Tensor], decoder: str) -> list[int]:
    """The Sequential indices of ``decoder``'s Conv1d layers, in order."""
    found = {int(k.split(".")[1]) for k in state if k.startswith(decoder + ".") and k.count(".") == 2}
    return sorted(found)


def _decoder_name(name: str, layers: list[int]) -> str | None:
    decoder, index, leaf = name.split(".", 2) if name.count(".") == 2 else (name, "", "")
    if decoder not in _DECODERS or not index.isdigit() or int(index) not in layers:
        return None
    position = layers.index(int(index))
    if position == 0:
        layer = "input"
    elif position == len(layers) - 1:
        layer = "output"
    else:
        layer = f"hidden.{position - 1}"
    return f"decoders.heads.{_DECODERS[decoder]}.{layer}.{leaf}"


def _residual_blocks(state: Mapping[str, torch.Tensor]) -> list[str]:
    """Prefixes of the release's residual blocks (every block has a ``conv3``; nothing else does)."""
    return sorted(k[: -len(".conv3.weight")] for k in state if k.endswith(".conv3.weight"))


def _drop_bn4(state: Mapping[str, torch.Tensor]) -> dict[str, torch.Tensor]:
    """``state`` without the residual blocks' ``bn4`` tensors, after checking they are exactly one weight
    and one bias per block, equal to ``downsample.0``'s where the block has a shortcut."""
    blocks = _residual_blocks(state)
    expected = {f"{b}.bn4.{leaf}" for b in blocks for leaf in ("weight", "bias")}
    found = {k for k in state if ".bn4." in k}
    if found != expected:
        missing, extra = sorted(expected - found), sorted(found - expected)
        raise ReleaseWeightsError(
            f"its bn4 norms are not one per residual block ({len(blocks)} blocks): "
            f"{len(missing)} missing (e.g. {missing[:3]}), {len(extra)} unexpected (e.g. {extra[:3]})"
        )
    for block in blocks:
        for leaf in ("weight", "bias"):
            shortcut = state.get(f"{block}.downsample.0.{leaf}")
            if shortcut is not None and not torch.equal(shortcut, state[f"{block}.bn4.{leaf}"]):
                raise ReleaseWeightsError(f"{block}.bn4.{leaf} differs from {block}.downsample.0.{leaf}, "
                                          "which the release's network saves as the same tensor")
    return {k: v for k, v in state.items() if k not in found}


def _require(state: Mapping[str, torch.Tensor], name: str) -> torch.Tensor:
    if name not in state:
        raise ReleaseWeightsError(f"no {name} (holds {len(state)} tensors, e.g. {sorted(state)[:3]})")
    return state[name]


def _block_width(state: Mapping[str, torch.Tensor], block: str) -> int:
    """Output width of a release residual block: its three convolutions' outputs concatenated."""
    return sum(int(_require(state, f"{block}.conv{i}.weight").shape[0]) for i in (1, 2, 3))


def release_model_config(state: Mapping[str, torch.Tensor]) -> ModelConfig:
    """The :class:`ModelConfig` of a release model state dict (``module.`` stripped): widths, stacks,
    hourglass depth and decoder sizes read from the tensors' shapes, the release's interpolation."""
    stem = _require(state, "image_filter.conv1.weight")
    stacks = {int(m.group(2)) for k in state if k.startswith("image_filter.")
              and (m := _STACK.match(k.removeprefix("image_filter."))) and m.group(1) == "m"}
    levels = {int(m.group(2)) for k in state if k.startswith("image_filter.m0.")
              and (m := _LEVEL.match(k.removeprefix("image_filter.m0.")))}
    if not stacks or not levels:
        raise ReleaseWeightsError("no hourglass m0 (image_filter.m0.b1_*)")
    df = _decoder_layers(state, "df")
    if len(df) < 2:
        raise ReleaseWeightsError(f"df has {len(df)} Conv1d layers (the release's has 4)")
    hidden = tuple(int(_require(state, f"df.{i}.weight").shape[0]) for i in df[:-1])
    parts = _decoder_layers(state, "part_predictor")
    num_parts = int(_require(state, f"part_predictor.{parts[-1]}.weight").shape[0]) if parts else 0
    return ModelConfig(
        resolution=RELEASE_RESOLUTION,
        input_channels=int(stem.shape[1]),
        stem_channels=int(stem.shape[0]),
        mid_channels=_block_width(state, "image_filter.conv2"),
        num_stacks=max(stacks) + 1,
        hourglass_depth=max(levels),
        channels=_block_width(state, "image_filter.conv4"),
        decoder_hidden=hidden,
        num_parts=num_parts,
        z0=DEFAULT_Z0,
        projection="perspective",
        outside_udf=5.0,
        hourglass_upsample="bicubic",
        hourglass_align_corners=True,
        sample_align_corners=True,
    )


def _reorder_input_columns(weight: torch.Tensor, config: ModelConfig) -> torch.Tensor:
    """A first decoder layer's (out, C + 3 + S) weight from [stack, xyz, skip] to [stack, skip, xyz]."""
    c = config.channels
    if weight.shape[1] != config.point_feature_size:
        raise ReleaseWeightsError(f"a first decoder layer reads {weight.shape[1]} features, the encoder "
                                  f"gives {config.point_feature_size} ({c} + 3 + {config.stem_channels})")
    return torch.cat([weight[:, :c], weight[:, c + 3:], weight[:, c:c + 3]], dim=1)


def release_to_toolkit(
    state: Mapping[str, torch.Tensor], config: ModelConfig | None = None
) -> dict[str, torch.Tensor]:
    """The release's model state dict (with or without ``module.``) as a :class:`ChoreNet` state dict.

    ``config`` defaults to :func:`release_model_config` of ``state``. Names follow the module docstring;
    a name no rule knows is kept as it is, so that a strict load reports it as unexpected. Raises
    :class:`ReleaseWeightsError` when the ``bn4`` norms are not the release's.
    """
    state = _drop_bn4(strip_ddp_prefix(state))
    config = config or release_model_config(state)
    layers = {d: _decoder_layers(state, d) for d in _DECODERS}
    out: dict[str, torch.Tensor] = {}
    for name, tensor in state.items():
        if name.startswith("image_filter."):
            mapped = _encoder_name(name.removeprefix("image_filter."), config.hourglass_depth)
        else:
            mapped = _decoder_name(name, layers.get(name.split(".")[0], []))
        if mapped is None:
            out[name] = tensor
            continue
        if mapped.startswith("decoders.") and mapped.endswith(".weight") and tensor.ndim == 3:
            tensor = tensor[..., 0]
            if ".input." in mapped:
                tensor = _reorder_input_columns(tensor, config)
        out[mapped] = tensor
    return out


def release_config(model: ModelConfig) -> ChoreConfig:
    """The release's configuration around ``model``: its losses and training settings (the toolkit's
    ``paper`` defaults, which are the release's), the PCA rotation target, ``weights_format``
    ``chore-release``."""
    return ChoreConfig(
        name="chore-release",
        model=model,
        loss=LossConfig(),
        train=TrainConfig(rotation_target=RELEASE_ROTATION_TARGET, precision="float32"),
        weights_format=RELEASE_WEIGHTS_FORMAT,
    )
