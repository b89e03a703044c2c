"""The CHORE network and training configurations: ``paper`` (the release setting) and ``tiny`` (CPU).

A configuration is three frozen dataclasses (model, loss, training) bundled in :class:`ChoreConfig`;
``to_dict`` / ``from_dict`` round-trip it through JSON so a checkpoint or run folder says exactly what
made it.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from typing import Any

from chore_eval.body.skeleton import NUM_PARTS
from chore_eval.model.variants import DEFAULT_Z0, VARIANT_PROJECTION

#: Precisions a run may ask for (``TrainConfig.precision``, ``chore-train --precision``); ``auto`` is
#: resolved by ``chore_eval.model.precision.choose_precision`` into one of :data:`ARITHMETICS`.
PRECISIONS = ("auto", "float32", "bfloat16")
#: The arithmetics a precision resolves to.
ARITHMETICS = ("float32", "bfloat16")
#: ModelConfig.hourglass_upsample choices (``F.interpolate`` modes).
UPSAMPLE_MODES = ("bilinear", "bicubic")
#: ChoreConfig.weights_format values: the toolkit's own checkpoints, or the CHORE release's trainer files
#: (``chore_eval.model.release_weights``).
#: ``weights_format`` of a checkpoint read from the release's ``.tar`` files.
RELEASE_WEIGHTS_FORMAT = "chore-release"
WEIGHTS_FORMATS = ("toolkit", RELEASE_WEIGHTS_FORMAT)


@dataclass(frozen=True)
class ModelConfig:
    """Network shape. ``resolution`` is the side of the square input crop in pixels."""

    resolution: int = 512
    input_channels: int = 5  # RGB (background zeroed), person mask, object mask
    stem_channels: int = 64  # 7×7 stride-2 conv output, also the detached skip feature
    mid_channels: int = 128  # the conv blocks between the stem and the hourglasses
    num_stacks: int = 5
    hourglass_depth: int = 2
    channels: int = 256  # hourglass width and per-stack feature size
    decoder_hidden: tuple[int, ...] = (128, 128, 128)
    num_parts: int = NUM_PARTS
    z0: float = DEFAULT_Z0  # metres; the point feature is (x, y, z − z0)
    projection: str = "perspective"  # "perspective" or "orthographic" (weak-perspective variant)
    outside_udf: float = 5.0  # UDF (metres) assigned to points that project outside the crop
    # How each hourglass level is upsampled back (``F.interpolate``): the toolkit's networks were trained
    # with bilinear, align_corners=False; the CHORE release uses bicubic, align_corners=True.
    hourglass_upsample: str = "bilinear"
    hourglass_align_corners: bool = False
    # ``grid_sample``'s align_corners when point features are read (the toolkit False, the release True).
    sample_align_corners: bool = False

    def __post_init__(self) -> None:
        if self.hourglass_upsample not in UPSAMPLE_MODES:
            raise ValueError(
                f"unknown hourglass_upsample {self.hourglass_upsample!r}; "
                f"choose one of {list(UPSAMPLE_MODES)}"
            )

    @property
    def point_feature_size(self) -> int:
        """Decoder input width: stack feature + skip feature + 3 coordinates (323 in the paper)."""
        return self.channels + self.stem_channels + 3


#: LossConfig.pose_reduction choices (chore_eval.model.training_losses explains each).
POSE_REDUCTIONS = ("release", "masked_points")


@dataclass(frozen=True)
class LossConfig:
    """Loss weights and thresholds (metres); the defaults are the CHORE release's training losses."""

    udf_clamp: float = 0.1
    w_udf_human: float = 1.0
    w_udf_object: float = 1.0
    w_parts: float = 0.006
    w_rotation: float = 500.0
    w_object_offset: float = 1000.0
    w_body_center: float = 1000.0
    pose_mask_distance: float = 0.05  # pose terms only at points this close to the GT surface
    # Part cross-entropy only at points this close to the body (None: every point, the release).
    parts_mask_distance: float | None = None
    # How the pose terms are averaged (chore_eval.model.training_losses): "release" (CHORE's get_errors,
    # exactly) or "masked_points" (over the masked points only; tiny's deviation).
    pose_reduction: str = "release"

    def __post_init__(self) -> None:
        if self.pose_reduction not in POSE_REDUCTIONS:
            raise ValueError(
                f"unknown pose_reduction {self.pose_reduction!r}; choose one of {list(POSE_REDUCTIONS)}"
            )


@dataclass(frozen=True)
class TrainConfig:
    """Optimisation and data drawing."""

    points_per_image: int = 20000
    # Fractions drawn from the three stored sigma sets (0.08, 0.02, 0.003 m): 200/9 800/10 000 of 20 000.
    sigma_fractions: tuple[float, float, float] = (0.01, 0.49, 0.5)
    batch_size: int = 15  # per process
    epochs: int = 80
    lr: float = 1e-3
    # Step decay points as fractions of the whole run: the paper's epochs 15 and 25 of 80.
    lr_decay_at: tuple[float, ...] = (15 / 80, 25 / 80)
    lr_gamma: float = 0.3
    rotation_target: str = "pca"  # "pca" (the release: PCA axes of the posed object) or "matrix"
    # Probability that a training draw is mirrored (x → −x, left/right parts swapped; exact, see
    # ``chore_eval.model.augment``). The release does not flip (0).
    horizontal_flip: float = 0.0
    checkpoint_every: int = 1000  # steps
    val_every: int = 500  # steps
    val_items: int = 16  # held-out items evaluated at each validation
    log_every: int = 10  # steps between CSV/learning-curve rewrites
    # "float32"; "bfloat16": training forward passes under autocast (encoder convolutions and the
    # decoders' hidden layers in bfloat16; decoder input/output layers, losses and weights in float32);
    # "auto": bfloat16 where the CPU or GPU does it natively, else float32 (chore_eval.model.precision).
    # A run's config.json and checkpoints hold the resolved value.
    precision: str = "float32"

    def __post_init__(self) -> None:
        if not 0.0 <= self.horizontal_flip <= 1.0:
            raise ValueError(f"horizontal_flip is a probability, got {self.horizontal_flip}")
        if self.precision not in PRECISIONS:
            raise ValueError(f"unknown precision {self.precision!r}; choose one of {list(PRECISIONS)}")


@dataclass(frozen=True)
class ChoreConfig:
    """A named, complete configuration. ``weights_format`` says where the weights came from: ``toolkit``
    (``chore-train``) or ``chore-release`` (the CHORE release's trainer files, read by
    ``chore_eval.model.checkpoint``), which selects the release's test-time input."""

    name: str
    model: ModelConfig = field(default_factory=ModelConfig)
    loss: LossConfig = field(default_factory=LossConfig)
    train: TrainConfig = field(default_factory=TrainConfig)
    weights_format: str = "toolkit"

    def __post_init__(self) -> None:
        if self.weights_format not in WEIGHTS_FORMATS:
            raise ValueError(
                f"unknown weights_format {self.weights_format!r}; choose one of {list(WEIGHTS_FORMATS)}"
            )

    def to_dict(self) -> dict[str, Any]:
        """A JSON-ready dict (tuples become lists)."""
        return dataclasses.asdict(self)

    def replace(self, **sections: Any) -> ChoreConfig:
        """A copy with some fields changed, e.g. ``replace(train={"batch_size": 2})``."""
        updates = {}
        for section, values in sections.items():
            if section in ("name", "weights_format"):
                updates[section] = values
                continue
            current = getattr(self, section)
            updates[section] = dataclasses.replace(current, **values)
        return dataclasses.replace(self, **updates)


def _build(cls: type, values: dict[str, Any]) -> Any:
    known = {f.name: f for f in dataclasses.fields(cls)}
    unknown = set(values) - set(known)
    if unknown:
        raise ValueError(f"unknown {cls.__name__} keys: {sorted(unknown)}")
    fixed = {k: tuple(v) if isinstance(v, list) else v for k, v in values.items()}
    return cls(**fixed)


#: The pose reduction of configurations saved before ``LossConfig.pose_reduction`` existed.
LEGACY_POSE_REDUCTION = "masked_points"


def config_from_dict(data: dict[str, Any]) -> ChoreConfig:
    """Inverse of :meth:`ChoreConfig.to_dict`; raises ValueError on unknown keys. A saved ``loss``
    section without ``pose_reduction`` (runs made before it existed) gets the reduction those runs
    trained with, :data:`LEGACY_POSE_REDUCTION`; fields saved before they existed (the model's
    interpolation, ``weights_format``) get their defaults, which are what those runs used."""
    loss = dict(data.get("loss", {}))
    if "loss" in data:
        loss.setdefault("pose_reduction", LEGACY_POSE_REDUCTION)
    return ChoreConfig(
        name=str(data.get("name", "custom")),
        model=_build(ModelConfig, data.get("model", {})),
        loss=_build(LossConfig, loss),
        train=_build(TrainConfig, data.get("train", {})),
        weights_format=str(data.get("weights_format", "toolkit")),
    )


def paper_config() -> ChoreConfig:
    """The release setting: 512² crops, 5 stacks of 256 channels, 20 000 points, batch 15, 80 epochs."""
    return ChoreConfig(name="paper")


def tiny_config() -> ChoreConfig:
    """A CPU setting that learns within about 20 minutes on two cores.

    128² crops, 2 stacks of 64 channels with hourglasses 4 levels deep (down to 2×2, so every pixel
    sees the whole person: telling a body's left from its right needs its facing direction), a
    32-channel stem, 64-channel middle blocks, 5 000 points per image, batch 4, ``auto`` precision
    (bfloat16 on CPUs with native bfloat16, float32 elsewhere).
    128² because steps are what a 20-minute run is short of, and a 128² step is much cheaper than a
    256² one; the decay points sit late because short runs need the full learning rate for most of
    their steps. Each choice was measured (reports/training/README.md, "What was measured to choose the
    configuration").
    """
    return ChoreConfig(
        name="tiny",
        model=ModelConfig(
            resolution=128, stem_channels=32, mid_channels=64, num_stacks=2, channels=64, hourglass_depth=4
        ),
        # Centre terms a tenth of the paper's, rotation a hundredth: with 5 000 points they would
        # otherwise outweigh the UDF terms about tenfold and steer the shared encoder during the few
        # hundred steps a CPU run has. The PCA rotation target of item format 1 (largest-entry sign
        # rule, which jumps as the object turns) never went to zero: even at a tenth its gradient on the
        # encoder outweighed every other term's (reports/training/README.md), so it got another factor
        # ten; not re-measured with format 2.
        # Parts are learnt only within 5 cm of the body (where the fitter uses them and where they are
        # evaluated) at ten times the paper's weight, the best of the weights measured
        # (reports/training/README.md).
        # Pose terms averaged over the masked points ("masked_points"), not the release's all-entries
        # mean: the weights above were tuned under this reduction; not compared with "release" at scale.
        loss=LossConfig(
            w_rotation=5.0,
            w_object_offset=100.0,
            w_body_center=100.0,
            w_parts=0.06,
            parts_mask_distance=0.05,
            pose_reduction="masked_points",
        ),
        train=TrainConfig(
            points_per_image=5000,
            batch_size=4,
            epochs=40,
            lr_decay_at=(0.6, 0.85),
            checkpoint_every=200,
            val_every=200,
            val_items=8,
            precision="auto",
        ),
    )


NAMED_CONFIGS = {"paper": paper_config, "tiny": tiny_config}


def named_config(name: str) -> ChoreConfig:
    """``paper`` or ``tiny``; raises ValueError naming the choices otherwise."""
    try:
        return NAMED_CONFIGS[name]()
    except KeyError:
        raise ValueError(f"unknown configuration {name!r}; choose one of {sorted(NAMED_CONFIGS)}") from None


def with_variant(config: ChoreConfig, variant: str) -> ChoreConfig:
    """The configuration with the projection that preprocessing ``variant`` needs."""
    if variant not in VARIANT_PROJECTION:
        raise ValueError(f"unknown variant {variant!r}; choose one of {sorted(VARIANT_PROJECTION)}")
    return config.replace(model={"projection": VARIANT_PROJECTION[variant]})
