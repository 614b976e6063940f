"""constraints.txt, the tested versions: it pins every dependency that pyproject.toml names,
each pin inside pyproject's range, and the environment the tests run in holds exactly those pins
(unless `scripts/test.sh --latest` asked for the newest releases)."""

from __future__ import annotations

import os
import tomllib
from importlib import metadata
from pathlib import Path

import pytest
from packaging.requirements import Requirement
from packaging.utils import canonicalize_name
from packaging.version import Version

ROOT = Path(__file__).resolve().parents[1]
# pinned elsewhere (scripts/setup.sh's REPBENCH_TORCH) or not installed by setup.sh (extras
# other than dev and ray)
NOT_PINNED_HERE = {"torch"}
PINNED_EXTRAS = ("dev", "ray")


def pins(text: str) -> dict[str, Version]:
    """{canonical name: version} of a constraints file's `name==version` lines."""
    out: dict[str, Version] = {}
    for n, raw in enumerate(text.splitlines(), 1):
        line = raw.split("#", 1)[0].strip()
        if not line:
            continue
        req = Requirement(line)
        specs = list(req.specifier)
        assert len(specs) == 1 and specs[0].operator == "==", f"constraints.txt:{n}: not a pin: {raw!r}"
        out[canonicalize_name(req.name)] = Version(specs[0].version)
    return out


def required() -> list[Requirement]:
    """The requirements of `pip install .[dev,ray]` on this platform (markers evaluated)."""
    project = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]
    lines = list(project["dependencies"])
    for extra in PINNED_EXTRAS:
        lines += project["optional-dependencies"][extra]
    reqs = [Requirement(line) for line in lines]
    return [r for r in reqs if r.marker is None or r.marker.evaluate()]


PINS = pins((ROOT / "constraints.txt").read_text())


def test_pins_reads_name_version_lines_and_refuses_ranges() -> None:
    assert pins("# c\nNumPy==2.4.6\n\nmypy_extensions==1.2.0  # x\n") == {
        "numpy": Version("2.4.6"),
        "mypy-extensions": Version("1.2.0"),
    }
    with pytest.raises(AssertionError, match="not a pin"):
        pins("numpy>=2\n")


def test_every_dependency_is_pinned_within_its_range() -> None:
    for req in required():
        name = canonicalize_name(req.name)
        if name in NOT_PINNED_HERE:
            continue
        assert name in PINS, f"{req.name} (pyproject.toml) has no pin in constraints.txt: run scripts/lock.sh"
        assert PINS[name] in req.specifier, f"constraints.txt pins {name}=={PINS[name]}, outside {req}"


def test_torch_is_left_to_setup_sh() -> None:
    # a torch pin here would fight REPBENCH_TORCH (another build of torch chosen on purpose)
    assert "torch" not in PINS


@pytest.mark.skipif(os.environ.get("REPBENCH_LATEST") == "1", reason="--latest: the newest releases")
def test_this_environment_holds_the_pinned_versions() -> None:
    wrong = []
    for req in required():
        name = canonicalize_name(req.name)
        if name in NOT_PINNED_HERE:
            continue
        try:
            have = Version(metadata.version(name))
        except metadata.PackageNotFoundError:
            wrong.append(f"{name}: not installed")
            continue
        if have != PINS[name]:
            wrong.append(f"{name}: {have} installed, constraints.txt pins {PINS[name]}")
    assert not wrong, "run bash scripts/setup.sh: " + "; ".join(wrong)
