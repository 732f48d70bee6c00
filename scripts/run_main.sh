#!/usr/bin/env bash
# The main job: reproduce Fig. 8 offline for the three DSM strategies and without governor.
set -euo pipefail
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
cd "$root"
bash scripts/setup_venv.sh
. scripts/env.sh
exec .venv/bin/python -m derg_ros.reproduce --out "${1:-out/fig8}"
