"""The install files: constraints that any package index can satisfy, and cover what setup.py asks for."""

from __future__ import annotations

import runpy
from pathlib import Path
from unittest import mock

import setuptools
from packaging.requirements import Requirement
from packaging.utils import canonicalize_name
from packaging.version import Version

REPO = Path(__file__).resolve().parents[1]


def _constraints() -> dict[str, Version]:
    pins = {}
    for line in (REPO / "constraints.txt").read_text().splitlines():
        line = line.split("#")[0].strip()
        if not line:
            continue
        name, sep, version = line.partition("==")
        assert sep, f"constraints.txt: {line!r} is not an exact pin"
        pins[canonicalize_name(name)] = Version(version)
    return pins


def _install_requires() -> list[Requirement]:
    """What setup.py asks for (install_requires and every extra), read by running it with setup() patched."""
    captured: dict = {}
    with mock.patch.object(setuptools, "setup", lambda **kw: captured.update(kw)):
        runpy.run_path(str(REPO / "setup.py"), run_name="__main__")
    extras = [r for reqs in captured.get("extras_require", {}).values() for r in reqs]
    return [Requirement(r) for r in captured["install_requires"] + extras]


def test_constraints_pin_no_local_version_label():
    # A local label (torch==2.13.0+cpu) is not served by the standard index: the install would fail.
    local = {name: str(v) for name, v in _constraints().items() if v.local is not None}
    assert not local, f"constraints.txt pins local versions {local}; pin the public release"


def test_every_requirement_is_pinned_within_its_range():
    pins = _constraints()
    for req in _install_requires():
        if req.marker is not None and not req.marker.evaluate():
            continue
        name = canonicalize_name(req.name)
        assert name in pins, f"{req.name} (setup.py) has no pin in constraints.txt"
        assert req.specifier.contains(pins[name], prereleases=True), (
            f"constraints.txt pins {name}=={pins[name]}, outside {req}"
        )
