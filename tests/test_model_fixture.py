"""The synthetic items of ``tests/fixtures/model_items.py``: exact UDFs and masks."""

from __future__ import annotations

import numpy as np
import pytest

from tests.fixtures.model_items import box_udf, make_item, sphere_udf


def test_item_udfs_are_exact_on_surfaces() -> None:
    rng = np.random.default_rng(3)
    item = make_item(rng, resolution=32)
    cx, cy, cz, r = item["sphere"]
    on = np.array([[cx + r, cy, cz]])
    assert sphere_udf(on, np.array([cx, cy, cz]), r)[0] == pytest.approx(0.0, abs=1e-12)
    box = item["box"]
    center, R, half = box[:3], box[3:12].reshape(3, 3), box[12:]
    corner = center + R @ half
    assert box_udf(corner[None], center, R, half)[0] == pytest.approx(0.0, abs=1e-9)
    assert box_udf(center[None], center, R, half)[0] == pytest.approx(half.min())
    # Near-surface set: distances of the order of its sigma.
    near = item["point_set"] == 2
    closest = np.minimum(item["udf_human"][near], item["udf_object"][near])
    assert np.median(closest) < 0.01


def test_item_masks_cover_both_shapes() -> None:
    item = make_item(np.random.default_rng(4), resolution=48)
    assert item["image"][3].astype(bool).sum() > 50
    assert item["image"][4].astype(bool).sum() > 10
    assert not (item["image"][3].astype(bool) & item["image"][4].astype(bool)).any()
