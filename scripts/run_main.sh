#!/usr/bin/env bash
# The main job: the Fig. 13 swarm (9 agents, U -> C -> B -> line -> start) through the ROS
# graph in real time (sim_world, radio_bridge, the agents, the goal player, an MCAP
# recorder), then summary.json and the figures from the log.
#   bash scripts/run_main.sh [OUT_DIR] [derg_run options, e.g. --layout process]
# sim_world and the agents ask for SCHED_RR (--realtime 10; where the permission is missing
# they say so and run at normal priority; --realtime 0 turns it off).
# Ctrl-C stops the whole graph cleanly. The offline Fig. 8 comparison of the core engine is
# `python -m derg_ros.tools.reproduce --out out/fig8`.
set -euo pipefail
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
cd "$root"
bash scripts/setup_venv.sh
. scripts/env.sh
out="${1:-out/fig13_graph}"
shift || true
exec .venv/bin/python -m derg_ros.nodes.derg_run scenarios/fig13.yaml --out "$out" \
  --domain-id "$ROS_DOMAIN_ID" --realtime 10 "$@"
