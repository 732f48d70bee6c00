"""derg_ros: Distributed Explicit Reference Governor for nano-quadrotor swarms.

The core (this package, minus ``nodes``) never imports rclpy.

Importing the package first drops numba's cached machine code beside the sources when any
source of ``derg_ros`` or ``derg_msgs_py`` changed since it was cached
(:func:`drop_stale_numba_caches`): numba checks only the file that defines a cached
function, so a kernel that calls into an edited module would otherwise run its old code.
"""

from __future__ import annotations

import hashlib
from pathlib import Path

__version__ = '0.1.0'

SOURCES_STAMP = 'derg_sources.sha256'
"""The file in each package's ``__pycache__`` that names the sources its cache was built
from."""


def sources_digest(roots: list[Path]) -> str:
    """SHA-256 of every ``.py`` file under ``roots`` (paths and contents, in order)."""
    digest = hashlib.sha256()
    for root in roots:
        for path in sorted(root.rglob('*.py')):
            digest.update(str(path.relative_to(root.parent)).encode())
            digest.update(path.read_bytes())
    return digest.hexdigest()


def drop_stale_numba_caches(roots: list[Path]) -> int:
    """Delete numba's cache files (``*.nbi``, ``*.nbc``) under ``roots`` when the stamp in
    the first root's ``__pycache__`` is not the digest of the sources, then write it.
    Returns the files deleted. A tree that cannot be written (a read-only install, whose
    sources do not change) is left as it is."""
    roots = [r for r in roots if r.is_dir()]
    if not roots:
        return 0
    stamp = roots[0] / '__pycache__' / SOURCES_STAMP
    digest = sources_digest(roots)
    try:
        if stamp.is_file() and stamp.read_text().strip() == digest:
            return 0
        dropped = 0
        for root in roots:
            for pattern in ('*.nbi', '*.nbc'):
                for path in root.rglob(pattern):
                    path.unlink(missing_ok=True)
                    dropped += 1
        stamp.parent.mkdir(exist_ok=True)
        stamp.write_text(digest + '\n')
        return dropped
    except OSError:
        return 0


drop_stale_numba_caches([Path(__file__).resolve().parent,
                         Path(__file__).resolve().parent.parent / 'derg_msgs_py'])
