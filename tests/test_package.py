"""The package's compiled-kernel cache follows every source file of the package,
not only the file of the kernel (numba's own cache misses imported changes)."""

from __future__ import annotations

import importlib.util
import shutil
from pathlib import Path

import pybench


def cache_dir_of(package: Path) -> Path:
    spec = importlib.util.spec_from_file_location("copied_pybench", package / "__init__.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module._numba_cache_dir()


def test_the_kernel_cache_moves_when_any_module_changes(tmp_path, monkeypatch):
    monkeypatch.setenv("NUMBA_CACHE_DIR", "set")  # the copy must not touch this process's setting
    package = tmp_path / "pybench"
    shutil.copytree(Path(pybench.__file__).parent, package, ignore=shutil.ignore_patterns("__pycache__"))
    before = cache_dir_of(package)
    assert before == cache_dir_of(package), "the same sources, the same cache"
    assert before.parent == package / "__pycache__"
    # A change to a module the in-process kernel imports from, not to the kernel's own file.
    simulator = next(package.rglob("simulator.py"))
    simulator.write_text(simulator.read_text() + "\n# a new layout\n")
    assert cache_dir_of(package) != before
