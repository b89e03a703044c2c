"""The dependency closure carries no non-commercial or no-redistribution licence."""

import pytest

from chore_eval.common.licences import check_closure, classify_licence, dependency_closure
from chore_eval.common.lock import read_lock


@pytest.mark.parametrize(
    "text",
    [
        "Software Copyright License for non-commercial scientific research purposes",  # SMPL/smplx
        "CC-BY-NC-4.0",
        "Max-Planck-Gesellschaft zur Foerderung der Wissenschaften e.V. (MPG) license",
        "This software may not be redistributed",
    ],
)
def test_forbidden_licences_are_recognised(text):
    assert classify_licence(text) == "forbidden"


PERMISSIVE = ["Apache-2.0", "MIT", "BSD-3-Clause AND 0BSD", "MPL-2.0 AND MIT", "LGPL-3.0"]


@pytest.mark.parametrize("text", PERMISSIVE)
def test_permissive_licences_are_accepted(text):
    assert classify_licence(text) == "ok"


def test_unrecognised_licence_is_not_accepted():
    assert classify_licence("Proprietary, all rights reserved") == "unknown"


def test_closure_contains_the_core_dependencies_and_is_locked():
    closure = dependency_closure()
    for name in ("numpy", "torch", "trimesh", "scipy", "pytest", "anny", "ray"):
        assert name in closure
    assert not set(closure) - set(read_lock()), "dependencies missing from the lock file"


def test_every_locked_dependency_has_an_accepted_licence():
    """Over the lock's distributions: what `make test` installs (tests/test_lock.py checks that)."""
    locked = read_lock()
    verdicts = check_closure(names=locked)
    assert {v.name for v in verdicts} == set(locked), "locked distributions not installed"
    bad = [f"{v.name}: {v.licence} ({v.verdict})" for v in verdicts if v.verdict != "ok"]
    assert not bad, "dependencies with unacceptable or unknown licences:\n" + "\n".join(bad)
    assert not {"smplx", "chumpy"} & {v.name for v in verdicts}
