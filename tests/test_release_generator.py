"""The release's generator semantics (the ``release`` profile's neural reconstruction), checked on an
analytic field: a sphere whose UDF is a known multiple of the distance, and pose fields that are the
query position itself, so every recorded field names the position it was read at."""

from __future__ import annotations

from collections.abc import Collection

import numpy as np
import pytest
import torch

from chore_eval.fitting.fit_config import fit_profile
from chore_eval.fitting.fit_frame import fit_camera
from chore_eval.fitting.start import field_estimates
from chore_eval.geometry.camera import kinect_color_intrinsics
from chore_eval.model.generator import release_surface_points
from chore_eval.model.predictor import PointFields

CENTRE = np.array([0.2, -0.1, 2.2])
RADIUS = 0.3
STEPS = 10


class SphereField:
    """UDF k·|‖p − c‖ − R| for both targets (k = 1: exact, one step reaches the surface; k < 1: every
    step keeps 1 − k of the distance); body centre field p, object offset 2p, rotation the identity,
    part logits linear in p. ``starts`` holds the points of each round's first query."""

    def __init__(self, k: float = 1.0):
        self.k = k
        self.calls: list[tuple[np.ndarray, tuple[str, ...]]] = []

    def __call__(self, points: torch.Tensor, heads: Collection[str] = ()) -> PointFields:
        self.calls.append((points.detach().numpy().astype(np.float64).copy(), tuple(heads)))
        c = torch.as_tensor(CENTRE, dtype=points.dtype)
        udf = self.k * ((points - c).norm(dim=-1) - RADIUS).abs()
        n = len(points)
        return PointFields(udf_human=udf, udf_object=udf, part_logits=points @ torch.ones(3, 14),
                           rotation=torch.eye(3).expand(n, 3, 3), body_center=points,
                           object_offset=2 * points, inside=torch.ones(n, dtype=torch.bool))

    def starts(self, round_index: int) -> np.ndarray:
        return self.calls[round_index * STEPS][0]


def _signed(points: np.ndarray) -> np.ndarray:
    return np.linalg.norm(points - CENTRE, axis=-1) - RADIUS


def test_round_zero_is_discarded_and_every_collected_point_kept() -> None:
    field = SphereField(k=1.0)
    out = release_surface_points(field, "udf_human", np.random.default_rng(0), count=5000)
    assert out.rounds == 2  # round 1 alone finds more than 5 000 points
    assert len(field.starts(0)) == 30000 and len(field.starts(1)) == 20000
    # Exact UDF: a start reaches the surface unless its UDF is at the clamp (2 m), where it cannot move.
    expected = int((np.abs(_signed(field.starts(1))) < 2.0).sum())
    assert len(out.points) == expected > 5000  # all of round 1, none of round 0's 30 000 starts
    assert np.abs(_signed(out.points)).max() < 1e-4
    for name, shape in (("part_logits", 14), ("body_center", 3), ("object_offset", 3)):
        assert out.fields[name].shape == (expected, shape)


def test_seeds_are_drawn_around_the_successful_start_points_with_sigma_clamp_over_three() -> None:
    field = SphereField(k=1.0)
    release_surface_points(field, "udf_human", np.random.default_rng(1), count=5000)
    start0 = field.starts(0)
    good = start0[np.abs(_signed(start0)) < 2.0]
    seeds = field.starts(1)
    assert len(seeds) == 20000
    sigma2 = (2.0 / 3.0) ** 2
    # Around the start points (spread over the 6 × 5 × 0.5 m box), not the end points (on a 0.3 m sphere).
    assert np.allclose(seeds.mean(axis=0), good.mean(axis=0), atol=0.05)
    assert np.allclose(seeds.var(axis=0), good.var(axis=0) + sigma2, rtol=0.05)
    assert seeds[:, 0].var() > 1.5


def test_filter_and_pose_fields_are_read_before_the_last_step_and_points_stored_after_it() -> None:
    field = SphereField(k=0.25)  # each step keeps 3/4 of the signed distance
    out = release_surface_points(field, "udf_object", np.random.default_rng(2), count=2000)
    assert len(out.points) >= 2000 and out.rounds > 2
    before = out.fields["body_center"]  # the body-centre field is the position it is read at
    after = _signed(out.points)
    # The stored points are one step (3/4 of the distance, along the same ray) past the read positions.
    assert np.allclose(after, 0.75 * _signed(before), atol=2e-6)
    ray_before = (before - CENTRE) / np.linalg.norm(before - CENTRE, axis=-1, keepdims=True)
    ray_after = (out.points - CENTRE) / np.linalg.norm(out.points - CENTRE, axis=-1, keepdims=True)
    assert np.allclose(ray_before, ray_after, atol=1e-5)
    assert np.allclose(out.fields["object_offset"], 2 * before, atol=1e-6)
    # The filter is f < 0.004 before the last step: |d_after| < 0.75·0.004/0.25 = 0.012, and the kept
    # points fill that range (a filter after the last step would keep up to 0.016).
    assert np.abs(after).max() < 0.012 and np.abs(after).max() > 0.0115
    # Only the last step's query asks for the pose heads.
    assert [heads for _, heads in field.calls[:STEPS]] == [("udf",)] * (STEPS - 1) + [
        ("udf", "parts", "rotation", "centers")]


@pytest.mark.parametrize("profile", ["release", "fast"])
def test_release_profile_averages_over_all_collected_points_and_fast_keeps_its_own(profile) -> None:
    config = fit_profile(profile).replace(init="neural")
    assert config.estimates.generator == ("release" if profile == "release" else "toolkit")
    K = kinect_color_intrinsics()
    camera = fit_camera(K, np.array([1024.0, 768.0, 1200.0]), 1200.0)
    mask = np.zeros((1536, 2048), bool)
    estimates = field_estimates(SphereField(k=1.0), camera, mask, mask, np.random.default_rng(3), config)
    if profile == "fast":  # the toolkit's generator: exactly 5 000 points, every round collected
        assert len(estimates.human_points) == len(estimates.object_points) == 5000
        assert "human_rounds" not in estimates.counts
    else:
        assert len(estimates.human_points) > 5000 and estimates.counts["human_rounds"] == 2
        assert estimates.counts["human_neural"] == len(estimates.human_points)
    # The means run over every point the generator returned (fields = the read position, here on the
    # sphere already, so the stored points themselves).
    assert np.allclose(estimates.body_center, estimates.human_points.mean(axis=0), atol=1e-5)
    assert np.allclose(estimates.object_offset, 2 * estimates.object_points.mean(axis=0), atol=1e-5)
    assert np.allclose(estimates.rotation_mean, np.eye(3))
