"""Licence check of the installed dependency closure of ``chore-toolkit``.

The toolkit is Apache-2.0, so no dependency may carry a non-commercial or no-redistribution licence
(the ``smplx`` code's Max Planck licence is the field's usual example). Each distribution is judged from
its metadata (``License-Expression``, ``License``, classifiers) and, when those are empty, the first
lines of the licence files it ships. Run ``python -m chore_eval.common.licences`` for the table; the
test suite checks every distribution of the lock file (``chore_eval.common.lock``), which is what
``make test`` installs.
"""

from __future__ import annotations

import importlib.metadata as md
import re
import sys
from collections.abc import Iterable
from dataclasses import dataclass

from packaging.requirements import Requirement

from chore_eval.common.lock import LOCKED_EXTRAS, PROJECT

#: Phrases that make a licence unacceptable for an Apache-2.0 toolkit.
FORBIDDEN_PATTERNS = (
    r"non[-\s]?commercial",
    r"\bCC[-\s]BY[-\s](?:\d\.\d[-\s])?NC",
    r"research purposes only",
    r"scientific,? non-commercial research",
    r"max[-\s]planck",
    r"not (?:be )?redistribut",
    r"no redistribution",
)

#: Licence names we accept (OSI permissive and weak-copyleft licences that allow redistribution).
ACCEPTED_PATTERNS = (
    r"apache", r"\bMIT\b", r"\bBSD\b", r"BSD-[23]-Clause", r"0BSD", r"\bPSF\b", r"Python Software Foundation",
    r"\bMPL\b", r"Mozilla Public", r"\bISC\b", r"\bZlib\b", r"\bLGPL", r"Lesser General Public", r"HPND",
    r"MIT-CMU", r"CC0", r"Unlicense", r"BSL-1\.0", r"Boost Software", r"Historical Permission",
    r"public domain",
)

#: Distributions that must never be in the closure, whatever their metadata says.
BANNED_DISTRIBUTIONS = ("smplx", "chumpy")


@dataclass(frozen=True)
class LicenceVerdict:
    """One distribution's licence text as found and the verdict: ``ok``, ``forbidden`` or ``unknown``."""

    name: str
    version: str
    licence: str
    verdict: str


def classify_licence(text: str) -> str:
    """``forbidden`` if ``text`` has a non-commercial/no-redistribution clause, ``ok`` if it names an
    accepted licence, else ``unknown``."""
    if any(re.search(p, text, re.IGNORECASE) for p in FORBIDDEN_PATTERNS):
        return "forbidden"
    if any(re.search(p, text, re.IGNORECASE) for p in ACCEPTED_PATTERNS):
        return "ok"
    return "unknown"


def _licence_text(dist: md.Distribution) -> str:
    meta = dist.metadata
    parts = [meta.get("License-Expression") or "", (meta.get("License") or "").split("\n")[0]]
    parts += [c for c in meta.get_all("Classifier") or [] if c.startswith("License ::")]
    text = " | ".join(p for p in parts if p.strip())
    if text:
        return text
    for file in dist.files or []:  # metadata silent: read the head of the shipped licence file
        if re.search(r"(LICEN[CS]E|COPYING)[^/]*$", file.name, re.IGNORECASE):
            try:
                return " ".join(file.read_text().split()[:60])
            except (OSError, UnicodeDecodeError):
                continue
    return ""


def dependency_closure(root: str = PROJECT, extras: tuple[str, ...] = LOCKED_EXTRAS) -> list[str]:
    """Names of installed distributions reachable from ``root`` (with ``extras``), root excluded."""
    seen: dict[str, None] = {}
    stack = [(root, set(extras))]
    while stack:
        name, active = stack.pop()
        try:
            dist = md.distribution(name)
        except md.PackageNotFoundError:
            continue
        for spec in dist.requires or []:
            req = Requirement(spec)
            env = [{"extra": e} for e in active] or [{"extra": ""}]
            if req.marker is not None and not any(req.marker.evaluate(e) for e in env):
                continue
            key = req.name.lower().replace("_", "-")
            if key not in seen:
                seen[key] = None
                stack.append((key, set(req.extras)))
    return sorted(seen)


def check_closure(root: str = PROJECT, names: Iterable[str] | None = None) -> list[LicenceVerdict]:
    """Verdicts for the installed distributions ``names`` (default: ``root``'s closure); banned names are
    ``forbidden``, names not installed are left out."""
    verdicts = []
    for name in dependency_closure(root) if names is None else sorted(names):
        try:
            dist = md.distribution(name)
        except md.PackageNotFoundError:
            continue
        text = _licence_text(dist)
        verdict = "forbidden" if name in BANNED_DISTRIBUTIONS else classify_licence(text)
        verdicts.append(LicenceVerdict(name, dist.version, text[:120], verdict))
    return verdicts


def main() -> int:
    verdicts = check_closure()
    for v in verdicts:
        print(f"{v.verdict:9s} {v.name}=={v.version}: {v.licence}")
    bad = [v for v in verdicts if v.verdict != "ok"]
    print(f"{len(verdicts)} distributions, {len(bad)} not accepted")
    return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main())
