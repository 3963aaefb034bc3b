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
