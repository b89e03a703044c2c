"""The body model object: SMPL-family arrays in, posed vertices and joints out (torch, differentiable)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import NamedTuple

import numpy as np
import torch

from chore_eval.body.keypoints import body25_keypoints
from chore_eval.body.lbs import linear_blend_skinning, posed_joints
from chore_eval.body.parts import part_labels_from_weights
from chore_eval.body.skeleton import NUM_SMPL_JOINTS, NUM_SMPLH_JOINTS, kinematic_levels

__all__ = ["BodyModel", "BodyOutput", "BodyModelData", "PosedBody"]


@dataclass(frozen=True)
class BodyModelData:
    """The arrays of one SMPL-family model (numpy, metres, rest pose facing +z with y up).

    template (V, 3); shapedirs (V, 3, L); posedirs (9(J−1), 3V) or None (no pose correctives);
    regressor (J, V) dense; weights (V, J); parents (J,); faces (F, 3);
    landmarks: BODY_25 vertex ids for nose, eyes, ears, toes and heels (see ``keypoints``) or None.
    """

    name: str
    gender: str
    template: np.ndarray
    shapedirs: np.ndarray
    posedirs: np.ndarray | None
    regressor: np.ndarray
    weights: np.ndarray
    parents: np.ndarray
    faces: np.ndarray
    landmarks: dict[str, int] | None = None
    source: str = ""


@dataclass
class BodyOutput:
    """``vertices`` (B, V, 3) and ``joints`` (B, J, 3), metres, in the frame the fit lives in."""

    vertices: torch.Tensor
    joints: torch.Tensor


class PosedBody(NamedTuple):
    """One posed body as numpy: ``vertices`` (V, 3) (None when only the joints were posed) and
    ``joints`` (J, 3), float64, metres."""

    vertices: np.ndarray | None
    joints: np.ndarray


class BodyModel(torch.nn.Module):
    """A posable SMPL or SMPL-H layout body (the free model too).

    Numpy attributes: ``faces`` (F, 3) int64, ``template`` (V, 3) rest vertices at zero shape,
    ``skinning_weights`` (V, J), ``part_labels`` (V,) ints 0..13, ``parents`` (J,),
    ``joint_regressor`` (J, V), ``shapedirs`` (V, 3, L). Call with torch tensors
    ``model(pose=(B, 3J), betas=(B, l ≤ L), trans=(B, 3))``: a 72-value SMPL pose given to a
    52-joint model is converted (fingers zero). ``trans`` is added to vertices and joints as is.
    """

    def __init__(self, data: BodyModelData) -> None:
        super().__init__()
        self.name = data.name
        self.gender = data.gender
        self.source = data.source
        num_joints = len(data.parents)
        if num_joints not in (NUM_SMPLH_JOINTS, NUM_SMPL_JOINTS):
            raise ValueError(
                f"{data.source or data.name}: {num_joints} joints; expected 52 (SMPL-H) or 24 (SMPL)"
            )
        self.faces = np.array(data.faces, dtype=np.int64)
        self.template = np.array(data.template, dtype=np.float64)
        self.skinning_weights = np.array(data.weights, dtype=np.float64)
        self.joint_regressor = np.array(data.regressor, dtype=np.float64)
        self.shapedirs = np.array(data.shapedirs, dtype=np.float64)
        self.parents = np.array(data.parents, dtype=np.int64)
        self.landmarks = dict(data.landmarks) if data.landmarks else None
        self.part_labels = part_labels_from_weights(self.skinning_weights)
        self.part_labels_source = "skinning weights"
        self._levels = [torch.as_tensor(level) for level in kinematic_levels(self.parents)]
        self.register_buffer("parents_t", torch.from_numpy(self.parents), persistent=False)

        def buf(name: str, array: np.ndarray) -> None:
            self.register_buffer(
                name, torch.from_numpy(np.array(array, dtype=np.float32)), persistent=False
            )

        buf("template_t", self.template)
        buf("shapedirs_t", self.shapedirs)
        buf("weights_t", self.skinning_weights)
        buf("joint_template_t", self.joint_regressor @ self.template)
        buf("joint_shapedirs_t", np.einsum("jv,vcl->jcl", self.joint_regressor, self.shapedirs))
        self.has_pose_correctives = data.posedirs is not None and bool(np.any(data.posedirs))
        if self.has_pose_correctives:
            buf("posedirs_t", data.posedirs)
        else:
            self.posedirs_t = None
        self._cast_cache: dict[torch.dtype, dict[str, torch.Tensor]] = {}

    def use_part_labels(self, labels: np.ndarray, source: str) -> None:
        """Replace the skinning-based ``part_labels`` by (V,) labels 0..13 read from ``source``."""
        labels = np.asarray(labels, dtype=np.int64)
        if labels.shape != (self.num_vertices,):
            raise ValueError(f"{source}: {labels.shape} part labels for a {self.num_vertices}-vertex model")
        self.part_labels = labels
        self.part_labels_source = source

    @property
    def num_vertices(self) -> int:
        return int(self.template.shape[0])

    @property
    def num_joints(self) -> int:
        return int(self.parents.shape[0])

    @property
    def num_betas(self) -> int:
        return int(self.shapedirs.shape[-1])

    @property
    def pose_size(self) -> int:
        return 3 * self.num_joints

    def _tensors(self, dtype: torch.dtype, device: torch.device) -> dict[str, torch.Tensor]:
        names = (
            "template_t",
            "shapedirs_t",
            "weights_t",
            "joint_template_t",
            "joint_shapedirs_t",
            "posedirs_t",
        )
        if dtype == self.template_t.dtype and device == self.template_t.device:
            return {n: getattr(self, n) for n in names}
        key = (dtype, device)
        if key not in self._cast_cache:
            self._cast_cache[key] = {
                n: None if getattr(self, n) is None else getattr(self, n).to(device, dtype) for n in names
            }
        return self._cast_cache[key]

    def _apply(self, fn, recurse=True):  # noqa: ANN001 - torch.nn.Module signature
        self._cast_cache = {}
        self._levels = [fn(level) for level in self._levels]  # index tensors follow the device
        return super()._apply(fn, recurse)

    def _inputs(
        self, pose: torch.Tensor | None, betas: torch.Tensor | None, trans: torch.Tensor | None
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor | None, dict[str, torch.Tensor]]:
        """Checked (pose, betas, trans) in one dtype and device, and the model's tensors in it."""
        given = next((t for t in (pose, betas, trans) if t is not None), None)
        dtype = given.dtype if given is not None else torch.float32
        device = given.device if given is not None else self.template_t.device
        if not dtype.is_floating_point:
            raise TypeError(f"body model inputs must be floating point tensors, got {dtype}")
        batch = given.shape[0] if given is not None else 1
        if pose is None:
            pose = torch.zeros(batch, self.pose_size, dtype=dtype, device=device)
        if pose.ndim != 2:
            raise ValueError(f"pose must be (B, {self.pose_size}), got shape {tuple(pose.shape)}")
        if pose.shape[1] == 72 and self.num_joints == NUM_SMPLH_JOINTS:
            from chore_eval.body.skeleton import smpl_to_smplh_pose

            pose = smpl_to_smplh_pose(pose)
        if pose.shape[1] != self.pose_size:
            raise ValueError(
                f"pose must be (B, {self.pose_size}) for this {self.num_joints}-joint model, "
                f"got shape {tuple(pose.shape)}"
            )
        if betas is None:
            betas = torch.zeros(batch, self.num_betas, dtype=dtype, device=device)
        if betas.ndim != 2 or betas.shape[1] > self.num_betas:
            raise ValueError(
                f"betas must be (B, l) with l <= {self.num_betas}, got shape {tuple(betas.shape)}"
            )
        for name, tensor in (("betas", betas), ("trans", trans)):
            if tensor is not None and tensor.shape[0] != pose.shape[0]:
                raise ValueError(f"{name} has batch {tensor.shape[0]} but pose has batch {pose.shape[0]}")
        if trans is not None:
            if trans.shape[-1] != 3:
                raise ValueError(f"trans must be (B, 3), got shape {tuple(trans.shape)}")
            trans = trans.to(dtype)
        return pose.to(dtype), betas.to(dtype), trans, self._tensors(dtype, device)

    def forward(
        self,
        pose: torch.Tensor | None = None,
        betas: torch.Tensor | None = None,
        trans: torch.Tensor | None = None,
    ) -> BodyOutput:
        """Posed body. ``pose`` (B, 3J) or (B, 72) axis-angle, ``betas`` (B, l), ``trans`` (B, 3);
        any may be None (zeros). Output dtype and device follow the first tensor given."""
        pose, betas, trans, t = self._inputs(pose, betas, trans)
        vertices, joints = linear_blend_skinning(
            pose,
            betas,
            t["template_t"],
            t["shapedirs_t"],
            t["joint_template_t"],
            t["joint_shapedirs_t"],
            t["weights_t"],
            self.parents_t,
            self._levels,
            t["posedirs_t"],
        )
        if trans is not None:
            offset = trans[:, None, :]
            vertices = vertices + offset
            joints = joints + offset
        return BodyOutput(vertices=vertices, joints=joints)

    def joints(
        self,
        pose: torch.Tensor | None = None,
        betas: torch.Tensor | None = None,
        trans: torch.Tensor | None = None,
    ) -> torch.Tensor:
        """(B, J, 3) posed joints, equal to ``forward(...).joints`` without skinning the vertices."""
        pose, betas, trans, t = self._inputs(pose, betas, trans)
        joints = posed_joints(
            pose, betas, t["joint_template_t"], t["joint_shapedirs_t"], self.parents_t, self._levels
        )
        return joints if trans is None else joints + trans[:, None, :]

    def pose_arrays(
        self,
        pose: np.ndarray,
        betas: np.ndarray | None = None,
        trans: np.ndarray | None = None,
        vertices: bool = True,
    ) -> PosedBody:
        """One body posed from numpy arrays, without gradients: the one way to turn fit or prediction
        parameters into a mesh. ``pose`` (3J,) or a 72-value SMPL pose (axis-angle, radians),
        ``betas`` (l ≤ L,), ``trans`` (3,) metres (None: zero shape, no translation). Computed in
        float64; the result is in the frame ``trans`` places the body in (the fit's frame).
        ``vertices=False`` poses the joints alone (:meth:`joints`, no skinning; ``vertices`` None)."""

        def row(values: np.ndarray | None) -> torch.Tensor | None:
            if values is None:
                return None
            return torch.as_tensor(np.asarray(values, dtype=np.float64).reshape(1, -1))

        inputs = {"pose": row(pose), "betas": row(betas), "trans": row(trans)}
        with torch.no_grad():
            if not vertices:
                return PosedBody(None, self.joints(**inputs)[0].numpy())
            out = self(**inputs)
        return PosedBody(out.vertices[0].numpy(), out.joints[0].numpy())

    def body25(
        self, vertices: np.ndarray | torch.Tensor, joints: np.ndarray | torch.Tensor
    ) -> np.ndarray | torch.Tensor:
        """(..., 25, 3) BODY_25-order keypoints from this model's (..., V, 3) vertices and (..., J, 3)
        joints (see ``keypoints.body25_keypoints``)."""
        if not self.landmarks:
            raise ValueError(f"{self.source or self.name}: no BODY_25 landmark vertices known for this model")
        return body25_keypoints(vertices, joints, self.landmarks)

    def extra_repr(self) -> str:
        return (
            f"name={self.name}, gender={self.gender}, vertices={self.num_vertices}, "
            f"joints={self.num_joints}, betas={self.num_betas}, pose_correctives={self.has_pose_correctives}"
        )
