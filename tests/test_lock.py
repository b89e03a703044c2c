"""The environment the tests run in is the lock file's (requirements/lock.txt), and the lock covers
pyproject.toml."""

from __future__ import annotations

import importlib.metadata as md
import tomllib

import pytest
from packaging.requirements import Requirement
from packaging.utils import canonicalize_name
from packaging.version import Version

from chore_eval.common.lock import (
    LOCK_FILE,
    LOCKED_EXTRAS,
    ROOT,
    installed_distributions,
    lock_mismatches,
    main,
    read_lock,
)

#: The platform the lock is compiled for (chore_eval.common.lock.PLATFORM, PYTHON_VERSION).
LOCK_ENVIRONMENT = {
    "python_version": "3.11",
    "python_full_version": "3.11.0",
    "platform_system": "Linux",
    "sys_platform": "linux",
    "platform_machine": "x86_64",
    "os_name": "posix",
    "implementation_name": "cpython",
    "platform_python_implementation": "CPython",
}


def test_installed_distributions_are_the_locked_ones():
    problems = lock_mismatches(read_lock(), installed_distributions())
    assert not problems, f"the environment differs from {LOCK_FILE}:\n" + "\n".join(problems)


def test_vendored_copies_on_sys_path_are_not_installed_distributions(tmp_path, monkeypatch):
    # As `import ray` puts ray/thirdparty_files (colorama, psutil with their .dist-info) on sys.path.
    vendored = tmp_path / "thirdparty_files" / "leftpad-1.0.dist-info"
    vendored.mkdir(parents=True)
    (vendored / "METADATA").write_text("Metadata-Version: 2.1\nName: leftpad\nVersion: 1.0\n")
    monkeypatch.syspath_prepend(str(vendored.parent))
    assert "leftpad" in {canonicalize_name(d.metadata["Name"]) for d in md.distributions()}
    assert "leftpad" not in installed_distributions()
    assert installed_distributions()["numpy"] == read_lock()["numpy"]


def test_a_hand_edited_pin_is_named(tmp_path, capsys):
    text = LOCK_FILE.read_text()
    installed = read_lock()["numpy"]
    edited = tmp_path / "lock.txt"
    edited.write_text(text.replace(f"\nnumpy=={installed} ", "\nnumpy==1.26.0 ", 1))
    assert read_lock(edited)["numpy"] == "1.26.0"
    assert lock_mismatches(read_lock(edited), {**read_lock(), "numpy": installed}) == [
        f"numpy is installed at {installed} but locked at 1.26.0"
    ]
    assert main(["check", "--lock", str(edited)]) == 1
    assert f"numpy is installed at {installed} but locked at 1.26.0" in capsys.readouterr().err


def test_missing_and_unlocked_distributions_are_named():
    problems = lock_mismatches({"numpy": "2.4.6", "scipy": "1.17.1"}, {"numpy": "2.4.6", "leftpad": "1.0"})
    assert problems == [
        "leftpad==1.0 is installed but not in the lock",
        "scipy==1.17.1 is locked but not installed",
    ]


def test_local_version_labels_must_match():
    assert lock_mismatches({"torch": "2.13.0+cpu"}, {"torch": "2.13.0"}) == [
        "torch is installed at 2.13.0 but locked at 2.13.0+cpu"
    ]
    assert lock_mismatches({"certifi": "2026.10.19.post1"}, {"certifi": "2026.10.19post1"}) == []


@pytest.mark.parametrize(
    ("line", "message"),
    [("numpy>=2", "not a 'name==version' pin"), ("numpy==2.4.6\nNumPy==2.4.6", "pinned twice")],
)
def test_malformed_locks_are_rejected(tmp_path, line, message):
    path = tmp_path / "lock.txt"
    path.write_text(f"# header\n{line}\n")
    with pytest.raises(ValueError, match=message):
        read_lock(path)


def test_lock_pins_torch_cpu_build_with_one_hash():
    text = LOCK_FILE.read_text()
    block = text.split("\ntorch==", 1)[1].split("# via", 1)[0]
    assert block.startswith("2.13.0+cpu ")
    assert block.count("--hash=sha256:") == 1
    assert not [name for name in read_lock() if name.startswith("nvidia-")], "CUDA packages in the lock"


def test_lock_satisfies_pyproject():
    """Every requirement of the default set and of each locked extra is pinned inside its range."""
    project = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]
    locked = read_lock()
    groups = {"": project["dependencies"]}
    groups.update({extra: project["optional-dependencies"][extra] for extra in LOCKED_EXTRAS})
    unmet = []
    for extra, specs in groups.items():
        for spec in specs:
            req = Requirement(spec)
            if req.marker is not None and not req.marker.evaluate({**LOCK_ENVIRONMENT, "extra": extra}):
                continue
            version = locked.get(canonicalize_name(req.name))
            if version is None or not req.specifier.contains(Version(version), prereleases=True):
                unmet.append(f"{spec} (locked: {version})")
    assert not unmet, "pyproject.toml asks for what the lock does not pin (run `make lock`):\n" + "\n".join(
        unmet
    )


def test_prune_uninstalls_only_what_the_lock_does_not_list(monkeypatch):
    import chore_eval.common.lock as lock

    calls = []
    monkeypatch.setattr(lock, "installed_distributions", lambda: {"numpy": "2.4.6", "py-spy": "0.4.4"})
    monkeypatch.setattr(lock.subprocess, "call", lambda command: calls.append(command) or 0)
    assert main(["prune"]) == 0
    assert len(calls) == 1 and calls[0][-1] == "py-spy" and "uninstall" in calls[0]
    assert "numpy" not in calls[0]
