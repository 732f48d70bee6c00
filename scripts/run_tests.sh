#!/usr/bin/env bash
# The test command: lint, then the whole pytest suite. Exit 5 (no tests) counts as failure.
set -uo pipefail
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
cd "$root"
bash scripts/setup_venv.sh || exit 1
. scripts/env.sh
.venv/bin/ruff check . || exit 1
.venv/bin/python -m pytest -q --durations=30 "$@"
rc=$?
if [ "$rc" -eq 5 ]; then
  echo "pytest collected no tests: failing" >&2
  exit 1
fi
exit "$rc"
