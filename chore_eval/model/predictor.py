"""Inference: encode one view once, then query the fields at any points, differentiably in the points.

Typical fitter loop::

    predictor = ChorePredictor.from_checkpoint("run/checkpoints/step_0002000.pt")
    view = predictor.encode(image, K, crop)          # (5, R, R) uint8, (3, 3), [cx, cy, side]
    fields = predictor.query(view, vertices)         # vertices (N, 3) torch, requires_grad=True
    loss = fields.udf_human.clamp(max=0.1).mean(); loss.backward()   # gradients reach the vertices

The weights are frozen (no gradients to them); outputs are in the frame of the camera the view was
encoded with, metres, float32.
The arithmetic follows ``precision`` (default ``auto``: bfloat16 autocast where the CPU or GPU has native
bfloat16, float32 elsewhere; ``chore_eval.model.precision``), read back from ``predictor.precision``.
``query(view, points, heads=("udf",))`` evaluates only the named decoders (the
others are None in the result): the UDF head alone costs about 40 % of all four.

**Test views: pass the virtual camera.** The depth-aware network learnt a fixed relation between a
body's size in the crop and its metric size at depth z0 (crops of the base side S = 1200·W/2048). At
test time ``chore_eval.model.inputs.prepare_test_view`` zooms the crop to r·S so the person looks like a
body of metric size at z0, and CHORE then queries the zoomed crop *as if it had side S*. So encode a
test view with its virtual intrinsics, ``encode(view.image, view.K_eff, view.crop)`` (or, the same,
``encode_prepared(view)``; equivalently ``encode(image, K, [cx, cy, S])``): the fields are then in
CHORE's virtual frame, where ``project(p, K_eff)`` is the real image pixel of a point p and a metric body
sits at z0. ``encode(image, K, zoomed_crop)`` would instead give an effective focal length f/r and
stretch every reconstruction by r (0.6–1.5) sideways. Training items (never zoomed) are encoded with
their own K and crop.
"""

from __future__ import annotations

from collections.abc import Collection
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from chore_eval.model.checkpoint import Checkpoint, read_checkpoint
from chore_eval.model.config import ChoreConfig
from chore_eval.model.data import network_tensor
from chore_eval.model.decoders import ALL_HEADS, check_heads
from chore_eval.model.encoder import EncodedImage
from chore_eval.model.inputs import PreparedView
from chore_eval.model.network import ChoreNet
from chore_eval.model.precision import PrecisionChoice, choose_precision, precision_autocast


@dataclass
class EncodedView:
    """One encoded view: the image features and the camera/crop that place points in them."""

    features: EncodedImage
    K: torch.Tensor  # (1, 3, 3)
    crop: torch.Tensor  # (1, 3)


@dataclass
class PointFields:
    """Fields at N points (last stack). Points outside the crop have UDF ``outside_udf`` (5 m).

    udf_human, udf_object (N,) metres (head ``udf``); part_logits (N, 14) (``parts``); rotation
    (N, 3, 3) (``rotation``); body_center (N, 3) and object_offset (N, 3) metres (``centers``);
    inside (N,) bool. The fields of a head that was not queried are None.
    """

    udf_human: torch.Tensor | None
    udf_object: torch.Tensor | None
    part_logits: torch.Tensor | None
    rotation: torch.Tensor | None
    body_center: torch.Tensor | None
    object_offset: torch.Tensor | None
    inside: torch.Tensor


def _as_tensor(array: np.ndarray | torch.Tensor, device: torch.device) -> torch.Tensor:
    return torch.as_tensor(
        np.asarray(array) if not isinstance(array, torch.Tensor) else array,
        dtype=torch.float32,
        device=device,
    )


class ChorePredictor:
    """A frozen network in eval mode on one device, in the arithmetic ``precision`` resolves to."""

    def __init__(
        self,
        model: ChoreNet,
        config: ChoreConfig | None = None,
        device: str | torch.device = "cpu",
        precision: str = "auto",
    ):
        self.device = torch.device(device)
        self.model = model.to(self.device).eval()
        for p in self.model.parameters():
            p.requires_grad_(False)
        self.config = config
        self.precision: PrecisionChoice = choose_precision(precision, self.device)

    @classmethod
    def from_checkpoint(
        cls, path: str | Path, device: str = "auto", precision: str = "auto"
    ) -> ChorePredictor:
        """The predictor of the checkpoint at ``path`` (:meth:`from_record`)."""
        return cls.from_record(read_checkpoint(path), device, precision)

    @classmethod
    def from_record(cls, checkpoint: Checkpoint, device: str = "auto",
                    precision: str = "auto") -> ChorePredictor:
        """The predictor of a checkpoint already read
        (:func:`~chore_eval.model.checkpoint.read_checkpoint`): its network on ``device`` ("auto": CUDA
        when available), in ``precision``."""
        if device == "auto":
            device = "cuda" if torch.cuda.is_available() else "cpu"
        return cls(checkpoint.network(device), checkpoint.config, device, precision)

    def _autocast(self) -> torch.autocast:
        return precision_autocast(self.precision.precision, self.device)

    @property
    def resolution(self) -> int:
        return self.model.config.resolution

    def encode(self, image: np.ndarray | torch.Tensor, K: np.ndarray, crop: np.ndarray) -> EncodedView:
        """Encode a (5, R, R) image (uint8 0..255 or float 0..1; resized to the network's resolution)
        with the (3, 3) intrinsics and [cx, cy, side] crop that place points in it. For a test view from
        ``prepare_test_view`` pass its ``K_eff`` (the module docstring says why), or use
        :meth:`encode_prepared`."""
        img = network_tensor(image, self.resolution).to(self.device)
        with torch.no_grad(), self._autocast():
            features = self.model.encode(img[None])
        # float32 once: the feature sampling runs in float32 under autocast, which would otherwise cast
        # the bfloat16 maps again at every query (the same values either way)
        features = EncodedImage([m.float() for m in features.stacks], features.skip.float())
        return EncodedView(
            features, _as_tensor(K, self.device).reshape(1, 3, 3), _as_tensor(crop, self.device).reshape(1, 3)
        )

    def encode_prepared(self, view: PreparedView) -> EncodedView:
        """Encode a test view from ``prepare_test_view`` in its virtual camera (``view.K_eff``)."""
        return self.encode(view.image, view.K_eff, view.crop)

    def query(
        self,
        view: EncodedView,
        points: torch.Tensor | np.ndarray,
        heads: Collection[str] | None = None,
        chunk: int = 65536,
    ) -> PointFields:
        """Fields at (N, 3) points of the encoding camera's frame; differentiable with respect to
        ``points``. ``heads`` (default all of ``udf``, ``parts``, ``rotation``, ``centers``) selects
        the decoders evaluated; the fields of the others are None."""
        pts = points if isinstance(points, torch.Tensor) else torch.as_tensor(np.asarray(points))
        pts = pts.to(self.device, torch.float32)
        if pts.ndim != 2 or pts.shape[1] != 3:
            raise ValueError(f"points must be (N, 3), got {tuple(pts.shape)}")
        names = ALL_HEADS if heads is None else check_heads(heads)
        parts = []
        for start in range(0, max(len(pts), 1), chunk):
            with self._autocast():
                out = self.model.query(
                    view.features,
                    pts[None, start : start + chunk],
                    view.K,
                    view.crop,
                    stacks="last",
                    mask_outside=True,
                    heads=names,
                )[0]
            parts.append(out)

        def cat(name: str) -> torch.Tensor | None:
            if getattr(parts[0], name) is None:
                return None
            # squeeze, unbind and split rather than indexing: autograd's backward of a selection
            # allocates and fills a zero tensor of the whole input for each one
            pieces = [getattr(o, name).squeeze(0) for o in parts]
            return pieces[0] if len(pieces) == 1 else torch.cat(pieces)

        udf, centers, rotation = cat("udf"), cat("centers"), cat("rotation")
        udf_human, udf_object = (None, None) if udf is None else udf.unbind(1)
        body_center, object_offset = (None, None) if centers is None else centers.split(3, dim=1)
        return PointFields(
            udf_human=udf_human,
            udf_object=udf_object,
            part_logits=cat("parts"),
            rotation=None if rotation is None else rotation.reshape(-1, 3, 3),
            body_center=body_center,
            object_offset=object_offset,
            inside=cat("inside"),
        )
