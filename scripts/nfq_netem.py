"""netem's delay, jitter and loss in user space, for kernels built without sch_netem.

Run inside a network namespace (``ip netns exec NS``), it binds netfilter queue
``--queue``; an iptables rule of that namespace sends the link's outgoing packets to it
(``multihost.sh --netem-user`` adds ``-A OUTPUT -o eth0 -j NFQUEUE``). Each packet is
dropped with probability ``loss`` or released after ``delay`` + U(-jitter, +jitter), as
``tc qdisc add dev eth0 root netem delay D J loss P%`` does with its default (uniform)
jitter and no correlation: packets may overtake each other, as under netem.

    ip netns exec NS .venv/bin/python scripts/nfq_netem.py --queue 0 \
        --netem 'delay 20ms 5ms loss 10%' --seed 1 --stats OUT/netem_h1.json

It writes ``--stats`` (JSON) when SIGTERM, SIGINT or a closed queue stops it: packets
seen, dropped and released, the delays it actually imposed (min, median, p99, max), its
CPU time, and the kernel's counters of packets the queue itself lost.
Packets stay in the kernel while they wait (COPY_META: no payload is copied).
"""

from __future__ import annotations

import argparse
import heapq
import json
import os
import random
import re
import select
import signal
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Protocol

_TIME = re.compile(r'^(\d+(?:\.\d+)?)(us|ms|s)$')
_PERCENT = re.compile(r'^(\d+(?:\.\d+)?)%$')
_UNIT_S = {'us': 1e-6, 'ms': 1e-3, 's': 1.0}


@dataclass(frozen=True)
class NetemSpec:
    """The impairment of one link's egress.

    delay: mean added latency [s]; jitter: half-width of its uniform spread [s];
    loss: probability that a packet is dropped [0, 1].
    """

    delay: float = 0.0
    jitter: float = 0.0
    loss: float = 0.0


def _seconds(word: str, text: str) -> float:
    match = _TIME.match(word)
    if not match:
        raise ValueError(f'{text!r}: {word!r} is not a time (e.g. 20ms, 500us, 0.1s)')
    return float(match[1]) * _UNIT_S[match[2]]


def parse_netem(text: str) -> NetemSpec:
    """The subset of tc-netem's syntax this tool imposes: ``delay TIME [JITTER]`` and
    ``loss PERCENT``, in any order. Anything else (correlation, distributions, rate,
    duplication, corruption) is refused by name, since it would be silently ignored."""
    words = text.split()
    delay = jitter = loss = 0.0
    i = 0
    while i < len(words):
        word = words[i]
        if word == 'delay' and i + 1 < len(words):
            delay = _seconds(words[i + 1], text)
            i += 2
            if i < len(words) and _TIME.match(words[i]):
                jitter = _seconds(words[i], text)
                i += 1
        elif word in ('loss', 'drop') and i + 1 < len(words):
            match = _PERCENT.match(words[i + 1])
            if not match or float(match[1]) > 100:
                raise ValueError(f'{text!r}: loss {words[i + 1]!r} is not a percentage 0-100%')
            loss = float(match[1]) / 100
            i += 2
        else:
            raise ValueError(f'{text!r}: {word!r} is not supported here; use '
                             "'delay TIME [JITTER]' and 'loss PERCENT%'")
    if jitter > delay:
        raise ValueError(f'{text!r}: a jitter larger than the delay would need negative '
                         'latencies')
    return NetemSpec(delay=delay, jitter=jitter, loss=loss)


class Verdict(Protocol):
    """What the queue hands over: a packet held in the kernel until one of these."""

    def accept(self) -> None: ...

    def drop(self) -> None: ...


class Delayer:
    """Holds packets until their release time [s, ``clock``'s], in release order."""

    def __init__(self, spec: NetemSpec, *, rng: random.Random,
                 clock: Callable[[], float] = time.monotonic) -> None:
        self.spec = spec
        self.rng = rng
        self.clock = clock
        self.waiting: list[tuple[float, int, float, Verdict]] = []
        self.seen = self.dropped = self.released = 0
        self.delays: list[float] = []

    def arrive(self, packet: Verdict) -> None:
        """A packet that left the host: drop it, or schedule its release."""
        self.seen += 1
        if self.spec.loss > 0 and self.rng.random() < self.spec.loss:
            self.dropped += 1
            packet.drop()
            return
        now = self.clock()
        latency = self.spec.delay + self.rng.uniform(-self.spec.jitter, self.spec.jitter)
        heapq.heappush(self.waiting, (now + latency, self.seen, now, packet))

    def release_due(self) -> float | None:
        """Accept every packet whose time has come; the seconds until the next one."""
        now = self.clock()
        while self.waiting and self.waiting[0][0] <= now:
            _, _, arrived, packet = heapq.heappop(self.waiting)
            packet.accept()
            self.released += 1
            self.delays.append(now - arrived)
            now = self.clock()
        return self.waiting[0][0] - now if self.waiting else None

    def stats(self) -> dict[str, Any]:
        """Counts and the delays imposed [s]."""
        d = sorted(self.delays)

        def q(p: float) -> float | None:
            return d[min(len(d) - 1, int(p * len(d)))] if d else None

        return {'spec': vars(self.spec), 'seen': self.seen, 'dropped': self.dropped,
                'released': self.released, 'waiting': len(self.waiting),
                'delay_s': {'min': d[0] if d else None, 'median': q(0.5), 'p99': q(0.99),
                            'max': d[-1] if d else None}}


def kernel_queue_counters(queue_num: int) -> dict[str, int] | None:
    """The kernel's own counters of queue ``queue_num`` in this namespace: packets it
    dropped because the queue was full (``queue_dropped``) or because this process's
    socket buffer was (``user_dropped``), and how many it queued (``id_sequence``)."""
    try:
        lines = Path('/proc/net/netfilter/nfnetlink_queue').read_text().splitlines()
    except OSError:
        return None
    for line in lines:
        f = line.split()
        if len(f) >= 8 and int(f[0]) == queue_num:
            return {'queued_now': int(f[2]), 'queue_dropped': int(f[5]),
                    'user_dropped': int(f[6]), 'id_sequence': int(f[7])}
    return None


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--queue', type=int, default=0, help='netfilter queue number')
    parser.add_argument('--netem', required=True, help="e.g. 'delay 20ms 5ms loss 10%%'")
    parser.add_argument('--seed', type=int, default=0)
    parser.add_argument('--stats', type=Path, default=None, help='JSON written on exit')
    parser.add_argument('--ready', type=Path, default=None,
                        help='file created once the queue is bound')
    parser.add_argument('--realtime', type=int, default=0, metavar='PRIO',
                        help='SCHED_RR priority (0: normal scheduling)')
    parser.add_argument('--check', action='store_true',
                        help='only check --netem and exit (0: it can be imposed)')
    args = parser.parse_args(argv)
    try:
        spec = parse_netem(args.netem)
    except ValueError as exc:
        print(f'nfq_netem: --netem {exc}', file=sys.stderr)
        return 2
    if args.check:
        return 0
    try:
        from netfilterqueue import COPY_META, NetfilterQueue
    except ImportError:
        print('nfq_netem: needs NetfilterQueue (pip install -r requirements-netem.txt, '
              'which builds against libnetfilter-queue-dev)', file=sys.stderr)
        return 2
    if args.realtime:
        os.sched_setscheduler(0, os.SCHED_RR, os.sched_param(args.realtime))
    delayer = Delayer(spec, rng=random.Random(args.seed))
    stop = False

    def on_signal(signum: int, frame: object) -> None:
        nonlocal stop
        stop = True

    signal.signal(signal.SIGTERM, on_signal)
    signal.signal(signal.SIGINT, on_signal)
    queue = NetfilterQueue()
    queue.bind(args.queue, delayer.arrive, max_len=65536, mode=COPY_META)
    if args.ready:
        args.ready.touch()
    fd = queue.get_fd()
    wall0, cpu0 = time.monotonic(), time.process_time()
    try:
        while not stop:
            wait = delayer.release_due()
            try:
                readable, _, _ = select.select([fd], [], [], 0.5 if wait is None else wait)
            except InterruptedError:
                continue
            if readable:
                queue.run(block=False)
    finally:
        kernel = kernel_queue_counters(args.queue)
        for _, _, _, packet in delayer.waiting:     # the namespace is going away: let
            packet.accept()                         # no packet die with the queue
        queue.unbind()
        if args.stats:
            stats = delayer.stats() | {'wall_s': time.monotonic() - wall0,
                                       'cpu_s': time.process_time() - cpu0,
                                       'kernel': kernel}
            args.stats.write_text(json.dumps(stats, indent=1) + '\n')
    return 0


if __name__ == '__main__':
    sys.exit(main())
