"""The fitter's speed paths give the same values as the plain definitions: BODY_25 keypoints gathered in
one index, the optimisation's thread setting."""

import numpy as np
import pytest
import torch

from chore_eval.body.keypoints import _JOINT_SLOTS, _LANDMARK_SLOTS, body25_keypoints
from chore_eval.common.parallel import torch_threads
from chore_eval.fitting.method import FIT_THREADS, ChoreOptions


def _landmarks(num_vertices: int) -> dict[str, int]:
    ids = np.random.default_rng(1).choice(num_vertices, size=len(_LANDMARK_SLOTS), replace=False)
    return {name: int(i) for name, i in zip(_LANDMARK_SLOTS.values(), ids, strict=True)}


def _slot_by_slot(vertices: np.ndarray, joints: np.ndarray, landmarks: dict[str, int]) -> np.ndarray:
    rows = []
    for slot in range(25):
        if slot in _LANDMARK_SLOTS:
            rows.append(vertices[..., landmarks[_LANDMARK_SLOTS[slot]], :])
        elif _JOINT_SLOTS[slot] < 0:
            rows.append(0.5 * (joints[..., 1, :] + joints[..., 2, :]))
        else:
            rows.append(joints[..., _JOINT_SLOTS[slot], :])
    return np.stack(rows, axis=-2)


@pytest.mark.parametrize("batch", [(), (2,)])
def test_body25_matches_its_slot_definition_in_numpy_and_torch(batch):
    rng = np.random.default_rng(0)
    vertices, joints = rng.normal(size=(*batch, 50, 3)), rng.normal(size=(*batch, 24, 3))
    landmarks = _landmarks(50)
    expected = _slot_by_slot(vertices, joints, landmarks)
    assert np.array_equal(body25_keypoints(vertices, joints, landmarks), expected)
    v = torch.as_tensor(vertices).requires_grad_(True)
    j = torch.as_tensor(joints).requires_grad_(True)
    kp = body25_keypoints(v, j, landmarks)
    assert np.array_equal(kp.detach().numpy(), expected)
    kp.sum().backward()  # each landmark vertex once, each hip half for mid-hip plus its own slot
    assert v.grad.sum().item() == pytest.approx(3 * len(_LANDMARK_SLOTS) * int(np.prod(batch or (1,))))
    assert j.grad[..., 1, :].numpy() == pytest.approx(1.5)


def test_torch_threads_sets_and_restores():
    before = torch.get_num_threads()
    with torch_threads(1):
        assert torch.get_num_threads() == 1
    assert torch.get_num_threads() == before
    with torch_threads(None):
        assert torch.get_num_threads() == before


def test_chore_options_threads():
    assert ChoreOptions().threads == FIT_THREADS == 1
    with pytest.raises(ValueError, match="--chore-threads"):
        ChoreOptions(threads=0)
