"""``derg_design``: solve, check and store the offline ERG design of a configuration
(Algorithm 1 lines 1-4).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from derg_ros.config.files import config_dir, load_yaml
from derg_ros.core.checks import ConfigError
from derg_ros.core.params import ErgParams
from derg_ros.design.offline import design_erg


def main(argv: list[str] | None = None) -> int:
    """``derg_design CONFIG [--json] [--write] [--out DIR] [--verify N]``: print the offline
    design (with ``--verify``, its boundary simulations), or store it for the nodes."""
    from derg_ros.config.scenario import load_scenario
    from derg_ros.config.vehicle import load_vehicle_config
    from derg_ros.design.store import (
        DESIGN_DIR,
        certify_design,
        check_failures,
        design_inputs,
        inputs_hash,
        shipped_designs,
        write_design,
    )

    parser = argparse.ArgumentParser(prog='derg_design', description=__doc__.splitlines()[0])
    parser.add_argument('config', nargs='+',
                        help='vehicle YAML (config/crazyflie.yaml) or scenarios')
    parser.add_argument('--json', action='store_true', help='print JSON (the default form)')
    parser.add_argument('--write', action='store_true',
                        help='store each design as <out>/<config name>.yaml, unless '
                             'the same design is shipped already')
    parser.add_argument('--out', default=None,
                        help=f'folder for --write (default: config/{DESIGN_DIR} of this '
                             f'package)')
    parser.add_argument('--verify', type=int, default=0, metavar='N',
                        help='also simulate the full 12-state loop from N states on the '
                             'boundary of each saturation set (reference held) and report '
                             'its worst thrusts; exit 1 if one leaves [T_min, T_max]')
    args = parser.parse_args(argv)
    out_dir = Path(args.out) if args.out else config_dir() / DESIGN_DIR
    failed = False
    for name in args.config:
        try:
            path = Path(name)
            if 'agents' in load_yaml(path):
                scenario = load_scenario(path)
                vehicle, gains, erg = scenario.vehicle, scenario.gains, scenario.erg
            else:
                vehicle, gains = load_vehicle_config(path)
                erg = ErgParams()
            result = design_erg(vehicle, gains, erg)
        except ConfigError as exc:
            print(f'derg_design: {exc}', file=sys.stderr)
            return 2
        except ImportError as exc:
            print(f'derg_design: solving the design needs cvxpy and clarabel ({exc.name} is '
                  f'not installed): pip install cvxpy-base clarabel (requirements.txt)',
                  file=sys.stderr)
            return 2
        if args.write:
            inputs = design_inputs(vehicle, gains, erg)
            target = out_dir / f'{path.stem}.yaml'
            same = shipped_designs(out_dir).get(inputs_hash(inputs))
            if same is not None and same[0] != target:      # one file per design
                print(f'derg_design: {path.name}: its design is shipped as {same[0]}')
                continue
            check = certify_design(result, vehicle, gains, erg.attitude_set)
            failures = check_failures(check)
            if failures:
                print(f'derg_design: {path.name}: not written, the full-loop check of its '
                      f'saturation set fails: {"; ".join(failures)}', file=sys.stderr)
                failed = True
                continue
            write_design(target, result, inputs, source=path.name, check=check)
            print(f'derg_design: wrote {target}')
            continue
        record = result.to_json()
        if args.verify:
            from derg_ros.core.control import Controller
            from derg_ros.design.verification import verify_design
            record['verification'] = verify_design(result, Controller(vehicle, gains),
                                                   n=args.verify)
            for name, row in record['verification'].items():
                if not row['limit_min'] <= row['thrust_min'] <= row['thrust_max'] <= \
                        row['limit_max']:
                    print(f'derg_design: {path.name}: {name} leaves the thrust limits from '
                          f'its boundary: [{row["thrust_min"]:.4f}, {row["thrust_max"]:.4f}]'
                          f' N against [{row["limit_min"]:.4f}, {row["limit_max"]:.4f}] N',
                          file=sys.stderr)
                    failed = True
        print(json.dumps(record, indent=2))
    return 1 if failed else 0


if __name__ == '__main__':
    sys.exit(main())
