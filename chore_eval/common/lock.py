"""The locked environment: ``requirements/lock.txt``, and whether a Python environment matches it.

The lock pins every distribution that ``make test``, ``make demo`` and ``.ci/run`` install (the project's
dependencies with the extras ``LOCKED_EXTRAS``, plus pip and setuptools) to one version with the sha256
of each of its files. ``uv pip compile`` writes it for CPython ``PYTHON_VERSION`` on ``PLATFORM``
(glibc 2.35 or newer) whatever machine runs it, so every machine resolves the same set.

    python -m chore_eval.common.lock check              # the running environment against the lock
    python -m chore_eval.common.lock prune              # uninstall what the lock does not list
    python -m chore_eval.common.lock update [--upgrade] # regenerate the lock (what `make lock` runs)

Only the standard library and ``packaging`` are imported, so this runs in a half-built environment.
"""

from __future__ import annotations

import argparse
import importlib.metadata as md
import re
import subprocess
import sys
import sysconfig
from pathlib import Path

from packaging.utils import canonicalize_name
from packaging.version import InvalidVersion, Version

__all__ = [
    "LOCK_FILE",
    "LOCKED_EXTRAS",
    "PROJECT",
    "read_lock",
    "installed_distributions",
    "lock_mismatches",
    "compile_command",
    "main",
]

ROOT = Path(__file__).resolve().parents[2]
LOCK_FILE = ROOT / "requirements" / "lock.txt"
#: Requirements the lock adds to pyproject.toml's (the installers, torch's CPU build).
LOCK_INPUT = ROOT / "requirements" / "lock.in"
#: Every optional-dependency set of pyproject.toml; the Makefile installs the whole lock.
LOCKED_EXTRAS = ("dev", "anny", "ray", "bench", "docs")
PROJECT = "chore-toolkit"
PYTHON_VERSION = "3.11"
#: open3d-cpu 0.20 ships manylinux_2_35 wheels only, so the lock targets glibc >= 2.35.
PLATFORM = "x86_64-manylinux_2_35"
#: Where this machine keeps the CPU build of torch (PyPI has only the CUDA build for Linux x86_64).
LOCAL_WHEELS = Path("/opt/wheels")

_PIN = re.compile(r"^([A-Za-z0-9][A-Za-z0-9._-]*)(?:\[[^\]]*\])?==([^\s;\\]+)")


def read_lock(path: str | Path = LOCK_FILE) -> dict[str, str]:
    """``{canonical name: version}`` of every ``name==version`` pin in a requirements-format lock file."""
    path = Path(path)
    try:
        text = path.read_text()
    except FileNotFoundError:
        raise FileNotFoundError(f"{path}: no lock file (run `make lock`)") from None
    pins: dict[str, str] = {}
    for number, line in enumerate(text.splitlines(), 1):
        if not line.strip() or line[0] in " \t#-":  # hashes, comments and options are indented or marked
            continue
        match = _PIN.match(line)
        if match is None:
            raise ValueError(f"{path}:{number}: not a 'name==version' pin: {line.strip()!r}")
        name = canonicalize_name(match.group(1))
        if name in pins:
            raise ValueError(f"{path}:{number}: {name} is pinned twice")
        pins[name] = match.group(2)
    if not pins:
        raise ValueError(f"{path}: no pins found")
    return pins


def environment_paths() -> list[str]:
    """The entries of ``sys.path`` that are this environment's site directories, in import order.

    Only these hold what pip installed. Packages may put their vendored copies on ``sys.path`` at
    import time: ``import ray`` adds ``ray/thirdparty_files`` (colorama and psutil with their
    ``.dist-info``), which would otherwise count as installed distributions missing from the lock.
    """
    site_dirs = {Path(sysconfig.get_path(key)).resolve() for key in ("purelib", "platlib")}
    return [entry for entry in sys.path if entry and Path(entry).resolve() in site_dirs]


def installed_distributions(exclude: tuple[str, ...] = (PROJECT,)) -> dict[str, str]:
    """``{canonical name: version}`` of the distributions installed in the running environment's site
    directories (first on sys.path wins, as for imports), without ``exclude``."""
    found: dict[str, str] = {}
    skip = {canonicalize_name(n) for n in exclude}
    for dist in md.distributions(path=environment_paths()):
        name = dist.metadata["Name"]
        if not name:
            continue
        key = canonicalize_name(name)
        if key not in skip and key not in found:
            found[key] = dist.version
    return found


def _same_version(a: str, b: str) -> bool:
    try:
        return Version(a) == Version(b)
    except InvalidVersion:
        return a == b


def lock_mismatches(locked: dict[str, str], installed: dict[str, str]) -> list[str]:
    """One line per distribution where ``installed`` differs from ``locked`` (both ``{name: version}``)."""
    problems = []
    for name in sorted(locked.keys() | installed.keys()):
        want, have = locked.get(name), installed.get(name)
        if want is None:
            problems.append(f"{name}=={have} is installed but not in the lock")
        elif have is None:
            problems.append(f"{name}=={want} is locked but not installed")
        elif not _same_version(want, have):
            problems.append(f"{name} is installed at {have} but locked at {want}")
    return problems


def compile_command(upgrade: bool = False, find_links: Path = LOCAL_WHEELS) -> list[str]:
    """The ``uv pip compile`` command line, run in the repository root, that rewrites the lock (its
    pins are kept where they still fit unless ``upgrade``)."""
    inputs = [str(p.relative_to(ROOT)) for p in (ROOT / "pyproject.toml", LOCK_INPUT)]
    command = [sys.executable, "-m", "uv", "pip", "compile", *inputs]
    for extra in LOCKED_EXTRAS:
        command += ["--extra", extra]
    command += [
        "--generate-hashes",
        "--python-version", PYTHON_VERSION,
        "--python-platform", PLATFORM,
        "--find-links", str(find_links),
        "--custom-compile-command", "make lock",
        "--no-progress",
        "--quiet",
        "--output-file", str(LOCK_FILE.relative_to(ROOT)),
    ]
    if upgrade:
        command.append("--upgrade")
    return command


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="python -m chore_eval.common.lock", description="Check or regenerate requirements/lock.txt."
    )
    sub = parser.add_subparsers(dest="command", required=True)
    check = sub.add_parser("check", help="compare the running environment with the lock (1 if they differ)")
    check.add_argument("--lock", type=Path, default=LOCK_FILE, help="lock file (requirements/lock.txt)")
    prune = sub.add_parser("prune", help="uninstall what the lock does not list (the project stays)")
    prune.add_argument("--lock", type=Path, default=LOCK_FILE, help="lock file (requirements/lock.txt)")
    update = sub.add_parser("update", help="regenerate the lock with uv (needs the dev extra's uv)")
    update.add_argument("--upgrade", action="store_true", help="newest allowed versions instead of kept pins")
    update.add_argument(
        "--find-links", type=Path, default=LOCAL_WHEELS,
        help="folder with the CPU torch wheel named in requirements/lock.in (default /opt/wheels)",
    )
    args = parser.parse_args(argv)
    if args.command == "prune":
        extra = sorted(set(installed_distributions()) - set(read_lock(args.lock)))
        if not extra:
            return 0
        print(f"lock: uninstalling what {args.lock.name} does not list: {' '.join(extra)}")
        return subprocess.call([sys.executable, "-m", "pip", "uninstall", "-y", "-q", *extra])
    if args.command == "check":
        try:
            problems = lock_mismatches(read_lock(args.lock), installed_distributions())
        except (OSError, ValueError) as exc:
            print(f"lock: {exc}", file=sys.stderr)
            return 2
        for line in problems:
            print(f"lock: {line}", file=sys.stderr)
        if problems:
            print(f"lock: the environment differs from {args.lock} (see above)", file=sys.stderr)
            return 1
        print(f"lock: the environment matches {args.lock}")
        return 0
    if not args.find_links.is_dir():
        print(f"lock: {args.find_links} is not a folder; pass --find-links DIR holding the wheel that "
              f"{LOCK_INPUT.name} pins for torch", file=sys.stderr)
        return 2
    return subprocess.call(compile_command(upgrade=args.upgrade, find_links=args.find_links), cwd=ROOT)


if __name__ == "__main__":
    sys.exit(main())
