"""Fig. 13 through the ROS graph under one fault level, imposed two ways: simulated by
radio_bridge over loopback, and by a real (virtual) network between namespace hosts
(scripts/multihost.sh, 3 hosts). Writes OUT/networks.json and OUT/networks.md.

    .venv/bin/python scripts/compare_networks.py --out results/network
        [--delay 0.02 --jitter 0.005 --loss 0.1] [--duration S] [--hosts 3] [--realtime 10]

Rows: loopback clean; loopback with radio_bridge's delay, jitter and loss; hosts clean;
hosts with ``tc netem delay D J loss L`` on every link. Where the kernel has no netem, the
netem row says why it is missing, and two rows stand in for it: the same delay, jitter and
loss imposed in user space (``multihost.sh --netem-user``, an NFQUEUE delayer per host),
and the loss alone in the kernel (nftables). Needs root for the host rows.
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
PY = str(ROOT / '.venv' / 'bin' / 'python')


def run(cmd: list[str], log: Path) -> int:
    """Run one graph in a process group of its own, stopped with it on Ctrl-C."""
    env = dict(os.environ, ROS_AUTOMATIC_DISCOVERY_RANGE='LOCALHOST')
    with log.open('w') as fh:
        proc = subprocess.Popen(cmd, cwd=ROOT, env=env, stdout=fh, stderr=subprocess.STDOUT,
                                start_new_session=True)
        try:
            return proc.wait()
        except KeyboardInterrupt:
            os.killpg(proc.pid, signal.SIGINT)
            proc.wait()
            raise


def figures(out: Path) -> dict:
    """The row of one run: safety, arrival and every 500 Hz node's tick figures."""
    summary = json.loads((out / 'summary.json').read_text())
    graph = json.loads((out / 'graph.json').read_text())
    agents = summary['agents']
    row = {'collisions': summary['collisions'],
           'min_pair_distance': summary['min_pair_distance'],
           'at_goal': sum(a['final_error'] < 0.1 for a in agents), 'agents': len(agents),
           'max_final_error': max(a['final_error'] for a in agents),
           'held_fraction': summary['held_fraction'], 'incomplete': summary['incomplete'],
           'ticks': {name: {k: t[k] for k in ('period_p50_ms', 'period_p99_ms',
                                              'period_max_ms', 'real_time_factor')}
                     for name, t in graph['ticks'].items()},
           'machine_busy': graph['machine_busy'], 'machine_steal': graph['machine_steal']}
    delayers = {p.stem.removeprefix('netem_'): json.loads(p.read_text())
                for p in sorted(out.glob('netem_h*.json'))}
    if delayers:
        row['delayers'] = delayers
    links = out / 'links.json'
    if links.exists():
        data = json.loads(links.read_text())
        row['links'] = {h: {'tx_packets': v['link'][0]['stats64']['tx']['packets'],
                            'rx_packets': v['link'][0]['stats64']['rx']['packets'],
                            'qdisc': [q['kind'] for q in v['qdisc']]}
                        for h, v in data.items()}
    return row


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--out', required=True)
    parser.add_argument('--delay', type=float, default=0.02, help='[s]')
    parser.add_argument('--jitter', type=float, default=0.005, help='[s]')
    parser.add_argument('--loss', type=float, default=0.1)
    parser.add_argument('--duration', type=float, default=None)
    parser.add_argument('--hosts', type=int, default=3)
    parser.add_argument('--realtime', type=int, default=0, metavar='PRIO',
                        help="derg_run's --realtime for every row (SCHED_RR; 0: off)")
    args = parser.parse_args(argv)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    common = ['--no-plots'] + (['--duration', str(args.duration)] if args.duration else []) \
        + (['--realtime', str(args.realtime)] if args.realtime else [])
    scen = 'scenarios/fig13.yaml'
    local = [PY, '-m', 'derg_ros.nodes.derg_run', scen]
    hosts = ['bash', 'scripts/multihost.sh', '--hosts', str(args.hosts)]
    netem = (f'delay {args.delay * 1e3:g}ms {args.jitter * 1e3:g}ms '
             f'loss {args.loss * 100:g}%')
    radio = (f'loopback, radio_bridge delay {args.delay:g} s + U(0, {args.jitter:g}) s, '
             f'loss {args.loss:g}')
    rows = {     # label: (run folder, command)
        'loopback, clean': ('loopback', local + ['--out', str(out / 'loopback'), *common]),
        radio: ('loopback_radio', local + [
            '--out', str(out / 'loopback_radio'), '--delay', str(args.delay), '--jitter',
            str(args.jitter), '--loss', str(args.loss), *common]),
        f'{args.hosts} hosts, clean': ('hosts', hosts + [scen, str(out / 'hosts'), *common]),
        f'{args.hosts} hosts, netem {netem}': ('hosts_netem', hosts + [
            '--netem', netem, scen, str(out / 'hosts_netem'), *common]),
    }
    results: dict = {}
    for label, (name, cmd) in rows.items():
        code = run(cmd, out / f'{name}.log')
        print(f'{label}: exit {code}', flush=True)
        if code == 3 and 'netem' in label:      # the kernel has no sch_netem
            said = (out / f'{name}.log').read_text().strip().splitlines()[-1]
            results[label] = {'missing': said}
            user = f'{args.hosts} hosts, user-space netem (NFQUEUE) {netem}'
            code = run(hosts + ['--netem-user', netem, scen, str(out / 'hosts_netem_user'),
                                *common], out / 'hosts_netem_user.log')
            print(f'{user}: exit {code}', flush=True)
            results[user] = {'exit_code': code, **figures(out / 'hosts_netem_user')}
            drop = f'{args.hosts} hosts, nftables loss {args.loss * 100:g} % (no delay)'
            code = run(hosts + ['--drop', f'{args.loss * 100:.0f}', scen,
                                str(out / 'hosts_drop'), *common], out / 'hosts_drop.log')
            print(f'{drop}: exit {code}', flush=True)
            results[drop] = {'exit_code': code, **figures(out / 'hosts_drop')}
            continue
        results[label] = {'exit_code': code, **figures(out / name)}
    (out / 'networks.json').write_text(json.dumps(results, indent=2))
    lines = ['| run | exit | C | min pair [m] | at goal | held | node: tick p50 / p99 / max '
             '[ms], RTF | busy / stolen cores |', '|---|---|---|---|---|---|---|---|']
    for label, r in results.items():
        if 'missing' in r:
            lines.append(f"| {label} | not run: {r['missing']} | | | | | | |")
            continue
        ticks = '; '.join(f"{n}: {t['period_p50_ms']:.1f} / {t['period_p99_ms']:.1f} / "
                          f"{t['period_max_ms']:.0f}, {t['real_time_factor']:.3f}"
                          for n, t in r['ticks'].items())
        lines.append(f"| {label} | {r['exit_code']} | {r['collisions']} | "
                     f"{r['min_pair_distance']:.3f} | {r['at_goal']}/{r['agents']} | "
                     f"{r['held_fraction']:.3f} | {ticks} | {r['machine_busy']:.2f} / "
                     f"{r['machine_steal']:.2f} |")
    for label, r in results.items():
        if r.get('delayers'):
            lines.append('')
            lines.append(f"{label}, what each host's delayer did:")
            for host, d in r['delayers'].items():
                q = d['delay_s']
                lines.append(
                    f"- {host}: {d['seen']} packets, {d['dropped']} dropped "
                    f"({d['dropped'] / max(d['seen'], 1):.1%}); delay min / median / p99 / max "
                    f"{q['min'] * 1e3:.1f} / {q['median'] * 1e3:.1f} / {q['p99'] * 1e3:.1f} / "
                    f"{q['max'] * 1e3:.1f} ms; {d['cpu_s']:.1f} s of CPU in {d['wall_s']:.0f} s")
    (out / 'networks.md').write_text('\n'.join(lines) + '\n')
    print('\n'.join(lines))
    return 0


if __name__ == '__main__':
    sys.exit(main())
