"""``derg_design``: solve, check and store the offline ERG design of a configuration
(Algorithm 1 lines 1-4).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from derg_ros.config.files import config_dir, load_yaml
from derg_ros.config.plant import IDENTIFIED_DIR
from derg_ros.core.checks import ConfigError
from derg_ros.core.params import ErgParams
from derg_ros.design.offline import design_erg


def build_parser() -> argparse.ArgumentParser:
    """The command line of ``derg_design``: every option with its default and help
    (docs/cli.md is generated from it)."""
    parser = argparse.ArgumentParser(prog='derg_design', description=__doc__.splitlines()[0])
    parser.add_argument('config', nargs='*',
                        help='vehicle YAML (config/crazyflie.yaml) or scenarios')
    parser.add_argument('--identified', default=None, metavar='PLANT',
                        help="first write the paper's model of an identified Crazyflie "
                             '(drone_models:first_principles:CONFIGURATION) as '
                             f'config/{IDENTIFIED_DIR}/CONFIGURATION.yaml, with the PSC gains '
                             'and R_a of config/crazyflie.yaml, and design it too')
    parser.add_argument('--json', action='store_true', help='print JSON (the default form)')
    parser.add_argument('--write', action='store_true',
                        help='store each design as <out>/<config name>.yaml, unless '
                             'the same design is shipped already')
    from derg_ros.design.store import DESIGN_DIR
    parser.add_argument('--out', default=None,
                        help=f'folder for --write (default: config/{DESIGN_DIR} of this '
                             f'package)')
    parser.add_argument('--verify', type=int, default=0, metavar='N',
                        help='also simulate the full 12-state loop from N states on the '
                             'boundary of each saturation set (reference held) and report '
                             'its worst thrusts; exit 1 if one leaves [T_min, T_max]')
    parser.epilog = (
        'With `--json`: the offline design (Algorithm 1 lines 1-4): prints `P`, `P_T`, '
        '`gamma_trad`, `gamma_opt_lyap`, `gamma_opt_inv`, `gamma_agent` (and each '
        "threshold's T_max/T_min parts). With `--write`: solves the offline design, "
        'checks its saturation set in the full 12-state loop for every strategy (400 '
        'starts on the set, the reference held for 2 s, `design.store.certify_design`), '
        'and ships it as `config/design/<name>.yaml` with its inputs (the whole vehicle, '
        "every PSC gain, S_a, ε, Δα and the attitude set), their SHA-256 and the check's "
        'results, one file per distinct design; a design that fails the check is not '
        'written (exit 1, naming the strategy, the starts that left the motor limits and '
        'the voltages). Every node and simulator loads the shipped design whose hash '
        'matches its parameters. A parameter set without one is solved and checked at '
        'start (cvxpy needed); a failed check for the strategy in use refuses the D-ERG '
        '(exit 2, one line), NF-only and the peers, which claim no certificate, are not '
        "checked. `test_design.py` fails when a shipped config's design is missing or "
        'stale.')
    return parser


def write_identified_vehicle(name: str) -> Path:
    """config/identified/CONFIGURATION.yaml of the identified plant ``name``
    (:func:`~derg_ros.config.plant.identified_vehicle_file`); returns its path."""
    from derg_ros.config.plant import (
        identified_vehicle_file,
        identified_vehicle_path,
        parse_plant,
    )

    plant = parse_plant(name)
    path = identified_vehicle_path(plant.configuration)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(identified_vehicle_file(plant, gains_from=config_dir() / 'crazyflie.yaml'))
    print(f'derg_design: wrote {path}')
    return path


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
        proven_section,
        shipped_designs,
        write_design,
    )

    parser = build_parser()
    args = parser.parse_args(argv)
    out_dir = Path(args.out) if args.out else config_dir() / DESIGN_DIR
    failed = False
    if args.identified:
        try:
            args.config.append(str(write_identified_vehicle(args.identified)))
        except ConfigError as exc:
            print(f'derg_design: {exc}', file=sys.stderr)
            return 2
    if not args.config:
        parser.error('give a vehicle or scenario file, or --identified PLANT')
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
            write_design(target, result, inputs, source=path.name, check=check,
                         proven=proven_section(vehicle, gains))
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
