"""Fill numba's cache for this checkout (``scripts/setup_venv.sh`` runs it): ``derg_warm``
(:mod:`derg_ros.nodes.warm`) on the sources of this checkout, a worktree's too, not an
install's.

    .venv/bin/python scripts/fill_cache.py
"""

from __future__ import annotations

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from derg_ros.nodes.warm import main  # noqa: E402  (after the checkout is on the path)

if __name__ == '__main__':
    sys.exit(main(['--quiet']))
