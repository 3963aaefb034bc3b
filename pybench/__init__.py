"""pybench: the Python bench of amsmc.

It simulates the electropneumatic rig, identifies the controller's model on it,
drives scenarios against the real controller over LCM or in process, and runs
campaigns and tuning on Ray.

The compiled (numba) kernels are cached on disk, in a directory named after a
hash of this package's sources: numba's own cache only notices a change to the
file of the function it compiled, not to the functions and constants it
imported from other modules (numba issues #1833 and #9483), so after an update
that touched only ``simulator.py`` the in-process engine's kernel would run
with the old workspace layout. A new hash is a new cache, recompiled once.
``NUMBA_CACHE_DIR`` set by the user wins.
"""

import hashlib
import os
from pathlib import Path

__all__ = ["__version__"]
__version__ = "0.1.0"


def _numba_cache_dir() -> Path:
    package = Path(__file__).resolve().parent
    digest = hashlib.sha256()
    for source in sorted(package.rglob("*.py")):
        digest.update(str(source.relative_to(package)).encode())
        digest.update(source.read_bytes())
    root = package / "__pycache__"
    if not os.access(package, os.W_OK):  # an installed, read-only package
        root = Path(os.environ.get("XDG_CACHE_HOME", Path.home() / ".cache")) / "amsmc"
    return root / f"numba-{digest.hexdigest()[:16]}"


if "NUMBA_CACHE_DIR" not in os.environ:  # before any pybench module imports numba
    os.environ["NUMBA_CACHE_DIR"] = str(_numba_cache_dir())
