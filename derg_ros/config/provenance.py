"""Where a result came from: the code's git commit (and whether the tree was dirty), the
versions of the packages that compute it, the command line and the time it started.

Written into a campaign's ``params.json`` (:mod:`derg_ros.campaign.runner`), one entry per
start or resume, so that runs made by different code can be told apart.
"""

from __future__ import annotations

import functools
import hashlib
import platform
import subprocess
import sys
import time
from importlib import metadata
from pathlib import Path

PACKAGES = ('derg_ros', 'numpy', 'numba', 'llvmlite', 'scipy', 'drone_models')
"""Distributions whose versions are recorded (the core's arithmetic depends on them;
drone_models' parameter files are the identified plants')."""


def _git(*args: str, tree: Path | None = None) -> str | None:
    """Output of a git command in ``tree``, by default the package's source tree (None
    outside a checkout)."""
    try:
        proc = subprocess.run(['git', *args], cwd=tree or Path(__file__).resolve().parent,
                              capture_output=True, text=True, timeout=10, check=False)
    except (OSError, subprocess.SubprocessError):
        return None
    return proc.stdout.strip() if proc.returncode == 0 else None


def _version(name: str) -> str | None:
    try:
        return metadata.version(name)
    except metadata.PackageNotFoundError:
        return None


def provenance(*, argv: list[str] | None = None, tree: Path | None = None) -> dict:
    """``git_commit`` (None outside a git checkout), ``git_dirty`` (uncommitted changes to
    tracked files), ``python``, ``platform``, ``versions`` of :data:`PACKAGES`,
    ``command`` (``argv``, default ``sys.argv``) and ``started_utc``. ``tree``: the
    checkout whose commit is recorded (default this package's)."""
    commit = _git('rev-parse', 'HEAD', tree=tree)
    status = (_git('status', '--porcelain', '--untracked-files=no', tree=tree) if commit
              else None)
    return {'git_commit': commit, 'git_dirty': None if status is None else bool(status),
            'python': platform.python_version(), 'platform': platform.platform(),
            'versions': {name: _version(name) for name in PACKAGES},
            'command': list(sys.argv if argv is None else argv),
            'started_utc': time.strftime('%Y-%m-%dT%H:%M:%SZ', time.gmtime())}


@functools.cache
def code_fingerprint() -> str:
    """sha256 of what a simulated run depends on: the package's Python sources, its config
    folder (the vehicle, the shipped designs) and the versions of :data:`PACKAGES`. Two
    processes with the same fingerprint give the same rows for the same run; a campaign's
    workers must share the client's (:mod:`derg_ros.campaign.engine`)."""
    from derg_ros.config.files import config_dir

    digest = hashlib.sha256()
    package = Path(__file__).resolve().parents[1]              # derg_ros/
    files = [(f'derg_ros/{p.relative_to(package)}', p) for p in package.rglob('*.py')]
    config = config_dir()
    files += [(f'config/{p.relative_to(config)}', p) for p in config.rglob('*') if p.is_file()]
    for name, path in sorted(files):
        digest.update(name.encode() + b'\0' + path.read_bytes() + b'\0')
    for name in PACKAGES[1:]:
        digest.update(f'{name}=={_version(name)}\0'.encode())
    return digest.hexdigest()
