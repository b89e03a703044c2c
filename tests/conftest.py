"""Shared pytest configuration. Fixture modules live in tests/fixtures/, one per area."""

import pytest
import torch

pytest_plugins = [
    "tests.fixtures.behave_tree",
    "tests.fixtures.synth_tree",
    "tests.fixtures.model_items",
]


@pytest.fixture(autouse=True)
def single_torch_thread():
    """One torch thread per test: the tests run many small tensor ops, and on a shared 2-core machine
    OpenMP hand-offs cost far more than they gain (steps measured up to 20× slower with two threads)."""
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(before)
