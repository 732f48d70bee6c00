"""scripts/nfq_netem.py: netem's delay, jitter and loss in user space. The parser and the
delayer against hand-worked cases; then, where namespaces, iptables and NetfilterQueue
are at hand, the kernel path: UDP datagrams from one namespace to another through it."""

from __future__ import annotations

import importlib.util
import json
import os
import random
import shutil
import subprocess
import sys
import time

import pytest
from conftest import ROOT, load_script  # noqa: I001

nfq = load_script('scripts/nfq_netem.py')


def test_the_issue_level_parses_as_tc_netem_reads_it():
    assert nfq.parse_netem('delay 20ms 5ms loss 10%') == nfq.NetemSpec(0.02, 0.005, 0.1)
    assert nfq.parse_netem('loss 2.5% delay 0.1s') == nfq.NetemSpec(0.1, 0.0, 0.025)
    assert nfq.parse_netem('delay 500us') == nfq.NetemSpec(0.0005, 0.0, 0.0)


@pytest.mark.parametrize('text', ['delay 20ms 5ms 25%', 'delay 20 ms', 'loss 120%',
                                  'delay 5ms 10ms', 'rate 1mbit', 'delay 20ms distribution '
                                  'normal'])
def test_what_it_would_ignore_is_refused_by_name(text):
    with pytest.raises(ValueError, match='delay|loss|jitter|supported'):
        nfq.parse_netem(text)


class FakePacket:
    def __init__(self, log: list, n: int) -> None:
        self.log, self.n = log, n

    def accept(self) -> None:
        self.log.append(('accept', self.n))

    def drop(self) -> None:
        self.log.append(('drop', self.n))


def test_every_packet_is_held_for_delay_plus_uniform_jitter_and_may_overtake():
    now = [0.0]
    log: list = []
    d = nfq.Delayer(nfq.NetemSpec(0.02, 0.005, 0.0), rng=random.Random(3),
                    clock=lambda: now[0])
    for n in range(2000):                   # one packet a millisecond
        now[0] = n * 1e-3
        d.arrive(FakePacket(log, n))
        d.release_due()
    while d.waiting:
        now[0] += 1e-4
        d.release_due()
    assert d.released == 2000 and d.dropped == 0
    assert min(d.delays) >= 0.015 and max(d.delays) <= 0.025 + 1e-4
    mean = sum(d.delays) / len(d.delays)
    assert abs(mean - 0.02) < 5e-4          # U(-5, 5) ms around 20 ms, released on 0.1 ms
    order = [n for _, n in log]
    assert sorted(order) == list(range(2000)) and order != sorted(order)   # reordered


def test_the_loss_share_is_the_level_and_a_dropped_packet_gets_its_verdict_at_once():
    log: list = []
    d = nfq.Delayer(nfq.NetemSpec(0.0, 0.0, 0.1), rng=random.Random(5), clock=lambda: 0.0)
    for n in range(10000):
        d.arrive(FakePacket(log, n))
    assert d.release_due() is None
    drops = sum(1 for v, _ in log if v == 'drop')
    assert 900 < drops < 1100 and drops == d.dropped     # 1000 +- 3.3 sigma
    assert len(log) == 10000 and d.stats()['released'] == 10000 - drops


def _kernel_path_missing() -> str | None:
    if os.geteuid() != 0 or shutil.which('ip') is None:
        return 'needs root and ip (network namespaces)'
    if shutil.which('iptables') is None:
        return 'no iptables (apt-get install iptables)'
    if importlib.util.find_spec('netfilterqueue') is None:
        return 'NetfilterQueue is not installed (pip install -r requirements-netem.txt)'
    return None


@pytest.mark.skipif(_kernel_path_missing() is not None, reason=str(_kernel_path_missing()))
def test_datagrams_between_two_namespaces_arrive_delayed_and_thinned(tmp_path):
    tag = f'nq{os.getpid()}'
    a, b = f'{tag}a', f'{tag}b'
    def sh(*cmd: str) -> None:
        subprocess.run(cmd, check=True, capture_output=True)

    sh('ip', 'netns', 'add', a)
    delayer = None
    try:
        sh('ip', 'netns', 'add', b)
        sh('ip', 'link', 'add', f'{tag}x', 'type', 'veth', 'peer', 'name', f'{tag}y')
        sh('ip', 'link', 'set', f'{tag}x', 'netns', a)
        sh('ip', 'link', 'set', f'{tag}y', 'netns', b)
        for ns, dev, addr in ((a, f'{tag}x', '10.203.0.1/24'), (b, f'{tag}y', '10.203.0.2/24')):
            sh('ip', '-n', ns, 'addr', 'add', addr, 'dev', dev)
            sh('ip', '-n', ns, 'link', 'set', dev, 'up')
        ready, stats = tmp_path / 'ready', tmp_path / 'stats.json'
        delayer = subprocess.Popen(
            ['ip', 'netns', 'exec', a, sys.executable, str(ROOT / 'scripts' / 'nfq_netem.py'),
             '--netem', 'delay 20ms 5ms loss 10%', '--seed', '1', '--stats', str(stats),
             '--ready', str(ready)])
        end = time.monotonic() + 20
        while not ready.exists() and time.monotonic() < end:
            time.sleep(0.05)
        assert ready.exists(), 'the delayer did not bind its queue'
        sh('ip', 'netns', 'exec', a, 'iptables', '-A', 'OUTPUT', '-o', f'{tag}x', '-j',
           'NFQUEUE', '--queue-num', '0')
        receiver = subprocess.Popen(
            ['ip', 'netns', 'exec', b, sys.executable, '-c', _RECEIVER, str(tmp_path / 'r')])
        time.sleep(1.0)
        subprocess.run(['ip', 'netns', 'exec', a, sys.executable, '-c', _SENDER, '10.203.0.2',
                        '1000'], check=True)
        receiver.wait(timeout=30)
        delayer.terminate()
        delayer.wait(timeout=10)
    finally:
        if delayer is not None and delayer.poll() is None:
            delayer.kill()
        for ns in (a, b):
            subprocess.run(['ip', 'netns', 'del', ns], check=False, capture_output=True)
    got = json.loads((tmp_path / 'r').read_text())
    latency = sorted(lat for _, lat in got)
    assert 850 <= len(got) <= 950, len(got)             # 10 % of 1000 lost, +- 5 %
    assert latency[0] >= 0.0148                         # never under delay - jitter
    assert abs(latency[len(latency) // 2] - 0.020) < 0.0015
    assert latency[int(0.9 * len(latency))] < 0.030     # a loaded machine adds a little
    s = json.loads(stats.read_text())
    assert s['seen'] >= 1000 and s['dropped'] == s['seen'] - s['released'] - s['waiting']


_SENDER = """
import socket, struct, sys, time
s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
for i in range(int(sys.argv[2])):
    s.sendto(struct.pack('!Id', i, time.monotonic()), (sys.argv[1], 9999))
    time.sleep(0.002)
"""

_RECEIVER = """
import json, socket, struct, sys, time
s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
s.bind(('0.0.0.0', 9999))
s.settimeout(3.0)
got = []
try:
    while True:
        data, _ = s.recvfrom(64)
        seq, t = struct.unpack('!Id', data)
        got.append((seq, time.monotonic() - t))
except socket.timeout:
    pass
json.dump(got, open(sys.argv[1], 'w'))
"""
