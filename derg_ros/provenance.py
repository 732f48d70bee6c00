"""Where a result came from: the code's git commit (and whether the tree was dirty), the
versions of the packages that compute it, the command line and the time it started.

Written into a campaign's ``params.json`` (:mod:`derg_ros.campaign.runner`), one entry per
start or resume, so that runs made by different code can be told apart.
"""

from __future__ import annotations

import platform
import subprocess
import sys
import time
from importlib import metadata
from pathlib import Path

PACKAGES = ('derg_ros', 'numpy', 'numba', 'llvmlite', 'scipy')
"""Distributions whose versions are recorded (the core's arithmetic depends on them)."""


def _git(*args: str) -> str | None:
    """Output of a git command in the package's source tree (None outside a checkout)."""
    try:
        proc = subprocess.run(['git', *args], cwd=Path(__file__).resolve().parent,
                              capture_output=True, text=True, timeout=10, check=False)
    except (OSError, subprocess.SubprocessError):
        return None
    return proc.stdout.strip() if proc.returncode == 0 else None


def _version(name: str) -> str | None:
    try:
        return metadata.version(name)
    except metadata.PackageNotFoundError:
        return None


def provenance(*, argv: list[str] | None = None) -> dict:
    """``git_commit`` (None outside a git checkout), ``git_dirty`` (uncommitted changes to
    tracked files), ``python``, ``platform``, ``versions`` of :data:`PACKAGES`,
    ``command`` (``argv``, default ``sys.argv``) and ``started_utc``."""
    commit = _git('rev-parse', 'HEAD')
    status = _git('status', '--porcelain', '--untracked-files=no') if commit else None
    return {'git_commit': commit, 'git_dirty': None if status is None else bool(status),
            'python': platform.python_version(), 'platform': platform.platform(),
            'versions': {name: _version(name) for name in PACKAGES},
            'command': list(sys.argv if argv is None else argv),
            'started_utc': time.strftime('%Y-%m-%dT%H:%M:%SZ', time.gmtime())}
