"""Shared fixtures: where the C++ build and the generated LCM types are.

`make test` builds first and exports AMSMC_BUILD_DIR and PYTHONPATH; running
pytest by hand works too once `make build` has run.
"""

from __future__ import annotations

import os
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
BUILD = Path(os.environ.get("AMSMC_BUILD_DIR", REPO / "build"))

# The generated Python types live in the build tree, never in the repository.
_types = BUILD / "lcmtypes"
if str(_types) not in sys.path:
    sys.path.insert(0, str(_types))


@pytest.fixture(scope="session")
def build_dir() -> Path:
    """The CMake build tree; fails with the command to run when it is missing."""
    if not (BUILD / "CMakeCache.txt").exists():
        pytest.fail(f"no C++ build at {BUILD}: run `make build` (or `make test`) first")
    return BUILD


@pytest.fixture(scope="session")
def repo_dir() -> Path:
    return REPO


# A short valid scenario (2 s, a 20 mm move) for tests of the scenario file and the runner.
SHORT_SCENARIO = """
name = "t"
duration_s = 2.0
[rig]
file = "{repo}/config/reference_rig.toml"
[controller]
file = "{repo}/config/reference_controller.toml"
[trajectory]
kind = "points"
positions = [0.0, 0.02]
move_s = 0.5
rest_s = 0.5
start_s = 0.2
"""


@pytest.fixture
def write_scenario(tmp_path):
    """A function writing SHORT_SCENARIO (plus ``extra``, with one ``replace``ment) to a file; returns its path."""

    def write(extra: str = "", replace: tuple[str, str] | None = None, name: str = "s.toml") -> Path:
        text = SHORT_SCENARIO.format(repo=REPO) + extra
        if replace:
            assert replace[0] in text, replace[0]
            text = text.replace(*replace)
        path = tmp_path / name
        path.write_text(text)
        return path

    return write
