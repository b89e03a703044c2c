"""chore-prep's outputs pinned: every array of two items, against ``tests/fixtures/prep_golden.npz``.

The golden file was written by the implementation before issue 20's third round of speed-ups (commit
cd51530), so any later speed work must leave these arrays as they were: integer arrays (parts,
point sets, the image) and the query points bit for bit, UDFs to float32 rounding (engines differ where
no fcpw wheel exists), the per-item floats to 1e-9. The items: one of the pipeline tests' tree (the
stand-in capsule body, all three variants) and one whose person is the shipped free body model (13 718
vertices: the nearest-vertex and bounded distance searches at a real body's size).

Rewrite the file only when the item content changes on purpose (with a new ITEM_FORMAT_VERSION):
``PYTHONPATH=. python -m tests.test_prep_golden --write``.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
import pytest

import chore_eval.body
from chore_eval.common.parallel import ExecutionOptions
from chore_eval.model.items import item_path, load_item
from chore_eval.model.variants import DEPTH_AWARE, VARIANTS
from preprocessing.pipeline import prepare_dataset
from preprocessing.prepare import PrepConfig
from preprocessing.targets import QuerySettings
from tests.test_prep_pipeline import (
    BODY,
    CONFIG,
    SEQ_TRAIN,
    write_free_model_tree,
    write_prep_tree,
)

GOLDEN = Path(__file__).parent / "fixtures" / "prep_golden.npz"
FREE_CONFIG = PrepConfig(variants=(DEPTH_AWARE,), queries=QuerySettings(counts=(500, 1000, 1000)),
                         resolution=32, seed=7)
SERIAL = ExecutionOptions(workers=1)


def _stand_in(num_vertices, gender, model_dir=None, part_labels=None):  # noqa: ANN001, ANN202
    return BODY


def prepared_arrays(tmp: Path) -> dict[str, np.ndarray]:
    """``<case>/<variant>/<key>`` → array, for the two golden items prepared into ``tmp``."""
    arrays = {}
    saved, chore_eval.body.shared_body_model_for_mesh = chore_eval.body.shared_body_model_for_mesh, _stand_in
    try:
        root = write_prep_tree(tmp / "capsule")
        prepare_dataset(root, tmp / "capsule-prep", CONFIG, execution=SERIAL, progress=False)
    finally:
        chore_eval.body.shared_body_model_for_mesh = saved
    for variant in VARIANTS:
        item = load_item(item_path(tmp / "capsule-prep", variant, SEQ_TRAIN, "t0001.000", 1))
        arrays.update({f"capsule/{variant}/{key}": value for key, value in item.items()})
    write_free_model_tree(tmp / "free")
    prepare_dataset(tmp / "free", tmp / "free-prep", FREE_CONFIG, execution=SERIAL, progress=False)
    item = load_item(item_path(tmp / "free-prep", DEPTH_AWARE, SEQ_TRAIN, "t0001.000", 1))
    arrays.update({f"free/{DEPTH_AWARE}/{key}": value for key, value in item.items()})
    return arrays


@pytest.mark.slow
def test_prepared_items_equal_the_golden_arrays(tmp_path):
    ours = prepared_arrays(tmp_path)
    with np.load(GOLDEN) as golden:
        expected = {key: golden[key] for key in golden.files}
    assert sorted(ours) == sorted(expected)
    for key, value in expected.items():
        got = ours[key]
        assert got.dtype == value.dtype and got.shape == value.shape, key
        if key.endswith(("/udf_human", "/udf_object")):
            np.testing.assert_allclose(got, value, rtol=0, atol=1e-6, err_msg=key)
        elif value.dtype.kind == "f" and not key.endswith("/points"):
            np.testing.assert_allclose(got, value, rtol=0, atol=1e-9, err_msg=key)
        else:
            np.testing.assert_array_equal(got, value, err_msg=key)


def main() -> None:
    import tempfile

    parser = argparse.ArgumentParser(description="Rewrite the golden arrays (see the module docstring).")
    parser.add_argument("--write", action="store_true", help=f"write {GOLDEN}")
    if not parser.parse_args().write:
        parser.error("pass --write to rewrite the golden file")
    with tempfile.TemporaryDirectory() as tmp:
        arrays = prepared_arrays(Path(tmp))
    np.savez_compressed(GOLDEN, **arrays)
    print(f"wrote {len(arrays)} arrays to {GOLDEN} ({GOLDEN.stat().st_size / 1024:.0f} KiB)")


if __name__ == "__main__":
    main()
