"""The held-out rotation initialisation error: R0 = SO3(B̄ᵀ·A) against the GT, modulo symmetries."""

from __future__ import annotations

import numpy as np
import pytest

from chore_eval.behave import BehaveRoot
from chore_eval.geometry.pca import pca_axes
from chore_eval.geometry.rotations import axis_angle_to_matrix, random_rotations
from chore_eval.model.data import ItemSet
from chore_eval.model.field_metrics import mean_rotation_fields
from chore_eval.model.heldout import rotation_init_errors
from chore_eval.model.items import item_path, write_item
from chore_eval.model.network import ChoreNet
from tests.fixtures.behave_tree import write_small_behave_tree
from tests.fixtures.model_items import make_item, micro_config

BOX, MONITOR = "Date01_Sub01_boxsmall", "Date03_Sub06_monitor"
HALF_TURN_Y = axis_angle_to_matrix(np.array([0.0, np.pi, 0.0]))


def test_errors_per_category_modulo_symmetries(tmp_path) -> None:
    root = BehaveRoot(write_small_behave_tree(tmp_path / "behave"))
    rng = np.random.default_rng(0)
    paths, fields = [], []
    for sequence, category in ((BOX, "boxsmall"), (MONITOR, "monitor")):
        A = pca_axes(root.template(category).vertices)
        for n, R in enumerate(random_rotations(3, rng)):
            item = make_item(rng, resolution=16)
            item["object_rotation"] = R
            path = item_path(tmp_path / "prep", "depth-aware", sequence, f"t{n:04d}.000", 1)
            write_item(path, item)
            # The prediction of the half-turned pose: the same box, a monitor seen from behind.
            paths.append(path)
            fields.append(A @ (R @ HALF_TURN_Y).T)
    fields.append(np.full((3, 3), np.nan))  # a view without near-object points is left out
    paths.append(paths[0])
    result = rotation_init_errors(root, paths, np.array(fields), "pca")
    box, monitor = result["per_category"]["boxsmall"], result["per_category"]["monitor"]
    assert box["views"] == 3 and box["median_deg"] == pytest.approx(0.0, abs=1e-3)
    assert box["symmetry"] == "4 rotations" and monitor["symmetry"] == "none"
    assert monitor["median_deg"] == pytest.approx(180.0, abs=1e-3)
    assert result["views"] == 6


def test_mean_rotation_fields_average_the_near_object_points(micro_prep) -> None:
    from chore_eval.model.data import find_items

    config = micro_config()
    paths = find_items(micro_prep, "depth-aware", "test")
    items = ItemSet(paths, config, seed=0)
    model = ChoreNet(config.model)
    means = mean_rotation_fields(model, items, [0, 1], config)
    assert means.shape == (2, 3, 3) and np.isfinite(means).all()
    far = config.replace(loss={"pose_mask_distance": -1.0})  # no point is that near: no mean
    assert np.isnan(mean_rotation_fields(model, items, [0], far)).all()
