"""Where numba keeps pmpar's compiled kernels: a directory per version of the sources.

numba's on-disk cache (``@njit(cache=True)``) keys an entry by the source
file and its modification time. A kernel that inlines a function from
another file (``inline="always"``, or a kernel factory) is not recompiled
when only that other file changes, and a stale entry can then be loaded
(seen once, in issue 5). So the cache directory is keyed by a hash of every
``.py`` file of the package and the numba version
(``~/.cache/pmpar/numba/<key>``, or ``$XDG_CACHE_HOME``): any change to the
sources starts a fresh cache, and nothing stale can be found. Older keys are
removed once unused for a day (the last few are kept, for switching between
checkouts).

A ``NUMBA_CACHE_DIR`` set by the user wins. If no cache directory can be
created, numba's own default (``__pycache__`` next to the sources) is left.
"""

from __future__ import annotations

import hashlib
import os
import shutil
import time
from pathlib import Path

#: cache directories of other source versions kept besides the current one, and
#: how long one must have gone unused before it is removed [s] (another checkout
#: may be running from it)
KEEP = 4
UNUSED = 24 * 3600.0


def source_key(package: Path, numba_version: str) -> str:
    """Hash of every ``.py`` file below ``package`` (path and bytes) and the numba version."""
    h = hashlib.sha256(numba_version.encode())
    for p in sorted(package.rglob("*.py")):
        h.update(p.relative_to(package).as_posix().encode())
        h.update(b"\0")
        h.update(p.read_bytes())
        h.update(b"\0")
    return h.hexdigest()[:16]


def configure() -> Path | None:
    """Point numba's cache at the directory of this source version; returns it (None: unset).

    Must run before any pmpar module defines its kernels (pmpar/__init__.py).
    """
    import numba

    if os.environ.get("NUMBA_CACHE_DIR"):
        return None
    base = Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache") / "pmpar" / "numba"
    here = base / source_key(Path(__file__).resolve().parent, numba.__version__)
    try:
        here.mkdir(parents=True, exist_ok=True)
        probe = here / f".write-test-{os.getpid()}"
        probe.touch()
        probe.unlink()
    except OSError:
        return None
    numba.config.CACHE_DIR = str(here)
    _prune(base, here)
    return here


def _prune(base: Path, here: Path) -> None:
    """Remove all but the KEEP most recently used other source versions (best effort)."""
    try:
        here.touch()  # most recently used
        others = sorted(
            (d for d in base.iterdir() if d.is_dir() and d != here),
            key=lambda d: d.stat().st_mtime,
            reverse=True,
        )
    except OSError:
        return
    now = time.time()
    for d in others[KEEP:]:
        try:
            if now - d.stat().st_mtime > UNUSED:
                shutil.rmtree(d, ignore_errors=True)
        except OSError:
            pass
