"""Reproduce Fig. 8 offline: the three DSM strategies side by side, and no governor.

``python -m derg_ros.tools.reproduce --out out/fig8 [--scenario YAML] [--no-plots]`` writes one
``derg_sim`` output directory per strategy and one without the governor (each with its
figures), and ``comparison.json``, and prints the table with the paper's figures beside
ours.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from derg_ros.config.files import config_dir
from derg_ros.config.scenario import load_scenario
from derg_ros.core.checks import ConfigError
from derg_ros.core.params import DSM_STRATEGIES
from derg_ros.tools.derg_sim import run

PAPER_PEAK_OPT_INV = 2.4
"""Peak speed of Opt Inv in Fig. 8 [m/s]."""
PAPER_RATIO_OPT_INV_TRAD = 2.76
"""Opt Inv / Trad Lyap peak-speed ratio in Fig. 8."""
DEFAULT_SCENARIO = 'scenarios/fig8.yaml'
"""Relative to the package's config directory (:func:`~derg_ros.config.files.config_dir`)."""


def reproduce_fig8(scenario_path: Path, out: Path, *, plots: bool = True) -> dict:
    """Run Fig. 8 with each strategy and without governor; return the comparison."""
    rows = {}
    for dsm in DSM_STRATEGIES:
        summary = run(load_scenario(scenario_path, dsm=dsm), out / dsm, plots=plots)
        rows[dsm] = summary['agents'][0]
    rows['no_governor'] = run(load_scenario(scenario_path, governor=False),
                              out / 'no_governor', plots=plots)['agents'][0]
    ratio = rows['opt_inv']['peak_speed'] / rows['trad_lyap']['peak_speed']
    comparison = {
        'rows': rows,
        'opt_inv_over_trad_peak_speed': ratio,
        'paper': {'opt_inv_over_trad_peak_speed': PAPER_RATIO_OPT_INV_TRAD,
                  'opt_inv_peak_speed': PAPER_PEAK_OPT_INV},
    }
    (out / 'comparison.json').write_text(json.dumps(comparison, indent=2))
    return comparison


def print_table(comparison: dict) -> None:
    """The comparison as a text table."""
    print(f"{'strategy':<12} {'peak [m/s]':>10} {'settle [s]':>10} {'U_min [V]':>9} "
          f"{'U_max [V]':>9} {'min DSM':>8} {'tilt [deg]':>10} {'unstable':>8}")
    for name, row in comparison['rows'].items():
        dsm = '-' if row['min_dsm'] is None else f"{row['min_dsm']:.3f}"
        print(f"{name:<12} {row['peak_speed']:>10.3f} {row['settling_time']:>10.2f} "
              f"{row['u_min']:>9.3f} {row['u_max']:>9.3f} {dsm:>8} "
              f"{row['peak_tilt_deg']:>10.1f} {str(row['unstable']):>8}")
    paper = comparison['paper']
    print(f"Opt Inv / Trad Lyap peak speed: {comparison['opt_inv_over_trad_peak_speed']:.2f} "
          f"(paper {paper['opt_inv_over_trad_peak_speed']}); Opt Inv peak "
          f"{comparison['rows']['opt_inv']['peak_speed']:.2f} m/s "
          f"(paper {paper['opt_inv_peak_speed']} m/s)")


def build_parser() -> argparse.ArgumentParser:
    """The command line of ``python -m derg_ros.tools.reproduce``: every option with its default
    and help (docs/cli.md is generated from it)."""
    parser = argparse.ArgumentParser(prog='python -m derg_ros.tools.reproduce',
                                     description=__doc__.splitlines()[0])
    parser.add_argument('--scenario', default=None,
                        help=f'scenario YAML (default: {DEFAULT_SCENARIO} of the package)')
    parser.add_argument('--out', default='out/fig8')
    parser.add_argument('--no-plots', action='store_true', help='write no figures')
    parser.epilog = (
        "The main job's Fig. 8 comparison.")
    return parser


def main(argv: list[str] | None = None) -> int:
    """Entry point of ``python -m derg_ros.tools.reproduce``."""
    parser = build_parser()
    args = parser.parse_args(argv)
    out = Path(args.out)
    scenario = Path(args.scenario) if args.scenario else config_dir() / DEFAULT_SCENARIO
    try:
        comparison = reproduce_fig8(scenario, out, plots=not args.no_plots)
    except ConfigError as exc:
        print(f'reproduce: {exc}', file=sys.stderr)
        return 2
    print_table(comparison)
    print(f'outputs in {out}/<strategy>/ (summary.json, trajectory.csv, agent1.png)')
    return 0


if __name__ == '__main__':
    sys.exit(main())
