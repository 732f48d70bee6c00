"""scripts/multihost.sh: a 3-agent swarm over 3 network-namespace hosts joined by a bridge
(sim_world, radio_bridge and the recorder on host 0, the agents on hosts 1 and 2), with
DDS discovery over that subnet only; and the same swarm through the user-space netem
(``--netem-user``, 20 ms +- 5 ms and 10 % loss on every link). Skipped, with the reason,
where network namespaces cannot be made (not root, no ``ip``) or the user-space netem has
no iptables or NetfilterQueue."""

from __future__ import annotations

import importlib.util
import json
import os
import shutil
import signal
import subprocess
import time

import pytest
from conftest import ROOT, child_env  # noqa: I001

pytestmark = [pytest.mark.slow, pytest.mark.ros]


def _namespaces_can_be_made() -> str | None:
    """None where this process can create a network namespace, else why not."""
    if shutil.which('ip') is None:
        return 'no ip command (iproute2)'
    if os.geteuid() != 0:
        return 'network namespaces need root (CAP_NET_ADMIN)'
    name = f'dergprobe{os.getpid()}'
    made = subprocess.run(['ip', 'netns', 'add', name], capture_output=True, text=True)
    if made.returncode != 0:
        return f'ip netns add failed: {made.stderr.strip()}'
    subprocess.run(['ip', 'netns', 'del', name], check=False)
    return None


WHY_NOT = _namespaces_can_be_made()
needs_netns = pytest.mark.skipif(WHY_NOT is not None, reason=str(WHY_NOT))


def namespaces_of(pid: int) -> list[str]:
    """The network namespaces that the script of process ``pid`` made (``d<pid>...``)."""
    listed = subprocess.run(['ip', 'netns', 'list'], capture_output=True, text=True).stdout
    return [line.split()[0] for line in listed.splitlines()
            if line.startswith(f'd{pid}h') or line.startswith(f'd{pid}sw')]


def fly_swarm3_over_three_hosts(out, *options: str) -> int:
    """Run multihost.sh on the 3-agent swarm for 15 s; check that it exited 0, removed
    its namespaces, and that every agent converged without a collision. Its pid."""
    proc = subprocess.Popen(['bash', 'scripts/multihost.sh', '--hosts', '3', *options,
                             'scenarios/swarm3.yaml', str(out), '--duration', '15',
                             '--no-plots'], cwd=ROOT, env=child_env(),
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                            start_new_session=True)
    try:
        text, _ = proc.communicate(timeout=300)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
    assert proc.returncode == 0, text
    assert namespaces_of(proc.pid) == [], 'namespaces left behind'
    summary = json.loads((out / 'summary.json').read_text())
    assert summary['collisions'] == 0 and not summary['incomplete'], summary
    for agent in summary['agents']:
        assert agent['final_error'] < 0.1, agent
    return proc.pid


@needs_netns
def test_three_agents_over_three_namespace_hosts_converge_over_their_network(tmp_path):
    out = tmp_path / 'mh'
    pid = fly_swarm3_over_three_hosts(out)
    graph = json.loads((out / 'graph.json').read_text())
    assert graph['agent_netns'] == f'd{pid}h1,d{pid}h2'
    assert set(graph['ticks']) >= {'sim_world', 'derg_swarm_h1', 'derg_swarm_h2'}
    assert graph['exit_codes']['derg_swarm_h1'] == 0 == graph['exit_codes']['derg_swarm_h2']
    links = json.loads((out / 'links.json').read_text())
    assert [links[h]['address'] for h in ('h0', 'h1', 'h2')] == [
        '10.201.0.1', '10.201.0.2', '10.201.0.3']
    for host in ('h0', 'h1', 'h2'):      # discovery and 15 s of 500 Hz streams crossed it
        stats = links[host]['link'][0]['stats64']
        assert stats['tx']['packets'] > 2000 and stats['rx']['packets'] > 2000, (host, stats)
    # the agent hosts' only route out is their namespace link: the odometry they flew on
    # came over it (the host-0 -> agent-host bytes exceed the p^v they sent back)
    assert links['h1']['link'][0]['stats64']['rx']['bytes'] > 1e6


@needs_netns
def test_ctrl_c_removes_every_namespace_the_script_made(tmp_path):
    proc = subprocess.Popen(['bash', 'scripts/multihost.sh', '--hosts', '2',
                             'scenarios/swarm3.yaml', str(tmp_path / 'c'), '--no-plots'],
                            cwd=ROOT, env=child_env(), stdout=subprocess.PIPE,
                            stderr=subprocess.STDOUT, text=True, start_new_session=True)
    try:
        end = time.monotonic() + 120
        while len(namespaces_of(proc.pid)) < 3 and time.monotonic() < end:
            time.sleep(0.1)
        assert len(namespaces_of(proc.pid)) == 3           # switch, h0 and h1
        time.sleep(3.0)                                    # derg_run is starting the nodes
        os.killpg(proc.pid, signal.SIGINT)                 # Ctrl-C reaches the whole group
        text, _ = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
    assert proc.returncode != 0, text
    assert namespaces_of(proc.pid) == [], text


def _user_netem_missing() -> str | None:
    if WHY_NOT is not None:
        return WHY_NOT
    if shutil.which('iptables') is None:
        return 'no iptables (apt-get install iptables)'
    if importlib.util.find_spec('netfilterqueue') is None and not os.path.exists(
            '/usr/include/libnetfilter_queue/libnetfilter_queue.h'):
        return 'neither NetfilterQueue nor libnetfilter-queue-dev to build it'
    return None


@pytest.mark.skipif(_user_netem_missing() is not None, reason=str(_user_netem_missing()))
def test_three_agents_converge_through_20_ms_5_ms_and_10_percent_loss_in_user_space(tmp_path):
    out = tmp_path / 'mhu'
    fly_swarm3_over_three_hosts(out, '--netem-user', 'delay 20ms 5ms loss 10%')
    for host in ('h0', 'h1', 'h2'):      # each delayer stopped, and wrote what it did
        d = json.loads((out / f'netem_{host}.json').read_text())
        assert d['seen'] > 2000, (host, d)
        assert 0.07 < d['dropped'] / d['seen'] < 0.13, (host, d)
        assert d['delay_s']['min'] >= 0.0149 and abs(d['delay_s']['median'] - 0.02) < 0.0015
