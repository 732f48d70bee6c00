#!/usr/bin/env bash
# Create and fill .venv at the repo root if it is missing or its requirements or entry points
# changed (setup.py: a console script that moved must be installed again).
set -euo pipefail
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
cd "$root"
py="${PYTHON:-python3}"
stamp=.venv/.requirements.sha
want="$(cat requirements.txt requirements-ros.txt requirements-nodeps.txt setup.py | sha256sum | cut -d' ' -f1)"
if [ ! -x .venv/bin/python ]; then
  "$py" -m venv .venv
fi
if [ "$(cat "$stamp" 2>/dev/null || true)" != "$want" ]; then
  .venv/bin/python -m pip install -q --upgrade pip
  .venv/bin/python -m pip install -q -r requirements.txt -r requirements-ros.txt
  .venv/bin/python -m pip install -q --no-deps -r requirements-nodeps.txt
  .venv/bin/python -m pip install -q --no-deps -e .
  echo "$want" > "$stamp"
fi
# numba's cache: every kernel of the nodes' ticks, so that no run compiles in flight (a
# warm cache only loads them: seconds)
.venv/bin/python scripts/fill_cache.py
