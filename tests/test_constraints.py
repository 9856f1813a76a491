"""constraints.txt pins every dependency pyproject.toml names, inside pyproject's ranges."""

from __future__ import annotations

import tomllib
from pathlib import Path

from packaging.requirements import Requirement
from packaging.utils import canonicalize_name
from packaging.version import Version

REPO = Path(__file__).resolve().parents[1]


def pins() -> dict[str, Version]:
    """``name -> version`` of the ``name==version`` lines of constraints.txt (comments skipped)."""
    out: dict[str, Version] = {}
    for line in (REPO / "constraints.txt").read_text().splitlines():
        line = line.split("#", 1)[0].strip()
        if not line:
            continue
        name, sep, version = line.partition("==")
        assert sep, f"not an exact pin: {line!r}"
        out[canonicalize_name(name)] = Version(version)
    return out


def requirements() -> list[Requirement]:
    project = tomllib.loads((REPO / "pyproject.toml").read_text())["project"]
    names = list(project["dependencies"])
    for extra in project["optional-dependencies"].values():
        names += extra
    return [Requirement(r) for r in names]


def test_every_dependency_is_pinned_within_its_range() -> None:
    pinned = pins()
    reqs = requirements()
    assert len(reqs) > 10
    for req in reqs:
        name = canonicalize_name(req.name)
        assert name in pinned, f"{req.name} has no pin in constraints.txt"
        assert req.specifier.contains(pinned[name], prereleases=True), f"{name}=={pinned[name]} outside {req}"


def test_torch_is_pinned_without_a_local_version() -> None:
    """``pip freeze`` writes ``torch==2.13.0+cpu``; pyproject's ``==2.13.0`` matches that too, but as a pin it
    would demand the local ``+cpu`` wheel, so the freeze's suffix must be stripped (constraints.txt's header)."""
    assert pins()["torch"] == Version("2.13.0")
