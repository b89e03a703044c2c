"""The fitter's speed paths give the same values as the plain definitions: BODY_25 keypoints gathered in
one index, the optimisation's thread setting, the multi-tensor Adam, skinning by unbind and split."""

import numpy as np
import pytest
import torch

from chore_eval.body.keypoints import _JOINT_SLOTS, _LANDMARK_SLOTS, body25_keypoints
from chore_eval.body.lbs import skin_vertices
from chore_eval.common.parallel import torch_threads
from chore_eval.fitting.method import FIT_THREADS, ChoreOptions
from chore_eval.fitting.optim import adam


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


def _adam_run(make) -> list[torch.Tensor]:
    """Parameters after 30 steps of a quadratic with noisy weights, one zero_grad per 10 steps."""
    torch.manual_seed(0)
    params = [torch.randn(1, n, requires_grad=True) for n in (3, 63, 2)]
    optimizer, noise = make(params), torch.Generator().manual_seed(1)
    for k in range(30):
        if k % 10 == 0:
            optimizer.zero_grad(set_to_none=True)
        sum(((p - 0.3) ** 2 * torch.rand(p.shape, generator=noise)).sum() for p in params).backward()
        optimizer.step()
    return [p.detach() for p in params]


def test_multi_tensor_adam_is_the_per_tensor_loop_bit_for_bit():
    ours = _adam_run(lambda params: adam(params, 0.006))
    loop = _adam_run(lambda params: torch.optim.Adam(params, lr=0.006, foreach=False))
    assert all(torch.equal(a, b) for a, b in zip(ours, loop, strict=True))


def test_skinning_equals_its_indexed_definition():
    torch.manual_seed(0)
    vertices = torch.randn(2, 40, 3, requires_grad=True)
    transforms = torch.randn(2, 5, 3, 4, requires_grad=True)
    weights = torch.rand(40, 5)
    ours = skin_vertices(vertices, weights, transforms)
    blended = (transforms.permute(0, 3, 2, 1).reshape(2, 12, 5) @ weights.T).reshape(2, 4, 3, -1)
    v = vertices.transpose(1, 2)
    plain = (blended[:, 0] * v[:, 0:1] + blended[:, 1] * v[:, 1:2] + blended[:, 2] * v[:, 2:3]
             + blended[:, 3]).transpose(1, 2)
    weights_out = torch.randn_like(ours)
    grads = torch.autograd.grad((ours * weights_out).sum(), (vertices, transforms))
    plain_grads = torch.autograd.grad((plain * weights_out).sum(), (vertices, transforms))
    assert torch.equal(ours, plain)
    assert all(torch.equal(a, b) for a, b in zip(grads, plain_grads, strict=True))
