"""Keep numba's on-disk cache honest across source changes.

numba (``@njit(cache=True)``) keys a cached function on its *own* file's modification time.
Code it inlines or calls from other modules, and module-level constants it freezes in (for
example ``controller.law.fast2dof.step2`` compiled into ``controller.sim.loop.run_loop``, or
``CAP_BAND`` from ``controller.law.stiffness`` in ``step2``), are not part of that key: after
an update that changes only the callee, a warm cache would go on running the old law. This
module hashes every source file whose functions are compiled and, when the hash differs from
the one recorded beside the cache, removes the project's cached machine code so that numba
compiles afresh. It runs once, when :mod:`controller` is imported (about a millisecond).
"""

from __future__ import annotations

import hashlib
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
# Packages whose compiled functions (or whose constants compiled into others) live here.
COMPILED_PACKAGES = ("controller", "server/insight")
STAMP_NAME = "numba-sources.sha256"  # in controller/__pycache__/


def sources_digest(root: Path = ROOT) -> str:
    """SHA-256 over the path and contents of every ``.py`` file of :data:`COMPILED_PACKAGES`."""
    digest = hashlib.sha256()
    for package in COMPILED_PACKAGES:
        for path in sorted((root / package).rglob("*.py")):
            digest.update(path.relative_to(root).as_posix().encode())
            digest.update(b"\0")
            digest.update(path.read_bytes())
            digest.update(b"\0")
    return digest.hexdigest()


def cached_files(root: Path = ROOT) -> list[Path]:
    """numba's index (``.nbi``) and code (``.nbc``) files under :data:`COMPILED_PACKAGES`."""
    found: list[Path] = []
    for package in COMPILED_PACKAGES:
        for cache in (root / package).rglob("__pycache__"):
            found.extend(p for p in cache.iterdir() if p.suffix in (".nbi", ".nbc"))
    return found


def invalidate_if_stale(root: Path = ROOT, stamp: Path | None = None) -> bool:
    """Remove the cached machine code when the compiled sources changed; ``True`` if it did.

    A read-only install (no write access beside the sources) is left as it is: numba then
    cannot write a cache either, so there is nothing stale to remove.
    """
    stamp = stamp or root / "controller" / "__pycache__" / STAMP_NAME
    try:
        digest = sources_digest(root)
        if stamp.is_file() and stamp.read_text().strip() == digest:
            return False
        for path in cached_files(root):
            path.unlink(missing_ok=True)
        stamp.parent.mkdir(parents=True, exist_ok=True)
        stamp.write_text(digest + "\n")
        return True
    except OSError:
        return False
