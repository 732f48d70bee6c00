"""What the in-process benchmarks share to time another checkout in the same run: one
repeat of a benchmark script in a fresh interpreter that imports the package from a given
git worktree (bench_tick.py, bench_sim_tick.py)."""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
from pathlib import Path


def child_result(script: str, code_dir: Path, argv: list[str], *, what: str) -> dict:
    """The last stdout line of ``script --child ARGV``, run with the package of
    ``code_dir`` (its working directory and ``PYTHONPATH``), decoded as JSON; exits with
    the child's stderr when it fails (``what`` names the run in the message)."""
    env = dict(os.environ, PYTHONPATH=str(code_dir), ROS_AUTOMATIC_DISCOVERY_RANGE='LOCALHOST')
    proc = subprocess.run([sys.executable, script, '--child', *argv], cwd=code_dir, env=env,
                          capture_output=True, text=True, timeout=1800)
    if proc.returncode != 0:
        raise SystemExit(f'{Path(script).name}: {what} with {code_dir} failed:\n'
                         f'{proc.stderr[-3000:]}')
    return json.loads(proc.stdout.strip().splitlines()[-1])


def run_in_child(domain_id: int, body) -> None:
    """A child's repeat: rclpy initialised on ``domain_id``, ``body()``'s result printed as
    the JSON line :func:`child_result` reads, rclpy shut down."""
    os.environ['ROS_DOMAIN_ID'] = str(domain_id)
    import rclpy
    rclpy.init(args=[])
    try:
        result = body()
    finally:
        rclpy.try_shutdown()
    print(json.dumps(result))


def add_side_by_side_arguments(parser, *, default_domain: int) -> None:
    """The options both in-process benchmarks take: the scenario, the repeats, a baseline
    worktree, the domain, cold caches, and the hidden ones of a child's repeat."""
    parser.add_argument('--scenario', default='fig13', help='a scenario of config/scenarios')
    parser.add_argument('--repeats', type=int, default=5)
    parser.add_argument('--baseline', type=Path, default=None,
                        help='a git worktree of another commit, timed alternately')
    parser.add_argument('--domain-id', type=int,
                        default=int(os.environ.get('ROS_DOMAIN_ID', default_domain)))
    parser.add_argument('--cold-mb', type=float, default=0.0,
                        help='read a buffer of this many MB before each tick (untimed): '
                             'every tick starts with cold caches')
    parser.add_argument('--child', action='store_true', help=argparse.SUPPRESS)
    parser.add_argument('--scenario-path', default=None, help=argparse.SUPPRESS)


def parse_side_by_side(parser, root: Path, child) -> argparse.Namespace | None:
    """The parsed options; None after running ``child(args)`` when this process is a
    child's repeat. Otherwise with ``scenario_path`` (the scenario of ``root``'s config)
    and ``trees`` ({'this': root, 'baseline': the worktree given}) set."""
    args = parser.parse_args()
    if args.child:
        child(args)
        return None
    args.scenario_path = root / 'config' / 'scenarios' / f'{args.scenario}.yaml'
    args.trees = {'this': root} | ({'baseline': args.baseline.resolve()} if args.baseline
                                   else {})
    return args
