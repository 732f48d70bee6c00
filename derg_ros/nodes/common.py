"""Shared node plumbing: config paths, ERG parameters, the executor loop, polled streams."""

from __future__ import annotations

import faulthandler
import gc
import json
import os
import re
import signal
import sys
import threading
import time
from collections.abc import Callable
from dataclasses import asdict
from pathlib import Path
from typing import Any

import numpy as np
import rclpy
from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor
from rclpy.exceptions import ParameterException
from rclpy.executors import ExternalShutdownException
from rclpy.node import Node
from rclpy.qos import HistoryPolicy

from derg_ros.config import ConfigError, ErgParams, config_dir, load_yaml, parse_erg
from derg_ros.pacing import FixedRateClock

READY = 'ready: spinning'
"""Logged by every node once it is built and about to spin (derg_run waits for it)."""
PLAYING = 'playing the schedule'
"""Logged by derg_goal --play and wand_teleop at scenario time 0 (derg_run's clock starts)."""


def now_seconds(node: Node) -> float:
    """The node's ROS time [s] (what every stamp in the graph is compared with)."""
    return node.get_clock().now().nanoseconds * 1e-9


def resolve_config(path: str) -> Path:
    """A config path as given, or relative to :func:`config_dir`."""
    p = Path(path)
    if p.is_absolute() or p.exists():
        return p
    return config_dir() / p


def describe(text: str, low: float | None = None, high: float | None = None,
             integer: bool = False, read_only: bool = True) -> ParameterDescriptor:
    """A parameter descriptor with a description and an optional range."""
    d = ParameterDescriptor(description=text, read_only=read_only)
    if low is not None:
        if integer:
            d.integer_range = [IntegerRange(from_value=int(low), to_value=int(high), step=1)]
        else:
            d.floating_point_range = [FloatingPointRange(from_value=float(low),
                                                         to_value=float(high), step=0.0)]
    return d


ERG_PARAMETERS = {
    'dsm': 'saturation DSM: trad_lyap (47) | opt_lyap (53) | opt_inv (55)',
    'kappa_s': 'kappa_s of the saturation DSM',
    'epsilon': 'epsilon of P (17), in (0, 1)',
    'delta_alpha': 'Delta alpha of the LMI (50) [rad]',
    'yaw_erg': 'govern yaw with (56)',
    'kappa_s_yaw': 'kappa_{s,psi} [rad/s]',
    'eta': 'smoothing radius of the attraction (27) [m]',
    'eta_psi': 'yaw smoothing [rad]',
    's_a': 'S_a, the maximum position error radius (38) [m]',
    'dt': 'governor period [s]',
    'reference_speed_max': 'cap on ||dp^v/dt|| [m/s] (the stale-data bound relies on it)',
}
TUNING_GROUPS = ('walls', 'obstacles', 'agents')
TUNING_FIELDS = {'kappa': 'kappa of the DSM', 'zeta': 'influence margin zeta [m]',
                 'delta': 'static safety margin delta [m]', 'alpha': 'circulation gain alpha'}


def declare_erg_parameters(node: Node, erg: ErgParams) -> None:
    """Declare ``erg.*`` parameters, defaulting to the scenario's values."""
    values = asdict(erg)
    for name, text in ERG_PARAMETERS.items():
        node.declare_parameter(f'erg.{name}', values[name], describe(text))
    for group in TUNING_GROUPS:
        for name, text in TUNING_FIELDS.items():
            node.declare_parameter(f'erg.{group}.{name}', float(values[group][name]),
                                   describe(f'{group}: {text}'))


def read_erg_parameters(node: Node) -> ErgParams:
    """ErgParams from the ``erg.*`` parameters, validated by the core (ConfigError names
    the field, e.g. ``erg.walls.delta``)."""
    data: dict[str, Any] = {n: node.get_parameter(f'erg.{n}').value for n in ERG_PARAMETERS}
    for group in TUNING_GROUPS:
        data[group] = {n: node.get_parameter(f'erg.{group}.{n}').value for n in TUNING_FIELDS}
    return parse_erg(data, 'erg')


def declare_realtime(node: Node) -> None:
    """Declare ``realtime_priority``, which :func:`run_node` applies at start."""
    node.declare_parameter('realtime_priority', 0, describe(
        'SCHED_RR priority of every thread of this process (1-99; 0: the normal scheduler); '
        'needs CAP_SYS_NICE or an rtprio limit (ulimit -r)', 0, 99, integer=True))


def declare_pacing(node: Node, dt: float, max_catch_up: int, most: int) -> FixedRateClock:
    """Declare ``max_catch_up`` (default as given, at most ``most``), ``tick_stats`` and
    ``realtime_priority`` (applied by :func:`run_node`); the node's :class:`FixedRateClock`."""
    declare_realtime(node)
    node.declare_parameter('max_catch_up', max_catch_up, describe(
        'steps made up at most in one late timer callback (missed ticks are caught up)', 1,
        most, integer=True))
    node.declare_parameter('tick_stats', '', describe(
        'write the tick statistics (share, period p50/p99) to this JSON file at exit'))
    return FixedRateClock(dt, node.get_parameter('max_catch_up').value)


def report_pacing(node: Node, clock: FixedRateClock) -> None:
    """Log the node's tick statistics; when ``tick_stats`` is set, write them there (JSON)
    and every callback's record beside it (``.npz``, for statistics over a window)."""
    node.get_logger().info(f'ticks: {clock.summary()}')
    path = node.get_parameter('tick_stats').value
    if path:
        Path(path).write_text(json.dumps({'node': node.get_name(), **clock.stats()}))
        np.savez_compressed(tick_record_path(path), dt=clock.dt, **clock.record())


def tick_record_path(stats_path: str | Path) -> Path:
    """Where :func:`report_pacing` puts the callback record of a ``tick_stats`` file."""
    path = Path(stats_path)
    return path.with_name(path.name.removesuffix('.json') + '.npz')


def set_realtime_priority(priority: int) -> tuple[bool, str]:
    """Put every thread of this process (the DDS ones too) under SCHED_RR at ``priority``.

    A fixed-rate loop that shares two cores with other processes is woken late by the
    normal scheduler; under SCHED_RR its timer runs as soon as it is due. Linux keeps 5% of
    each period for normal processes (``sched_rt_runtime_us``), so a node that cannot keep
    up does not freeze the machine. Returns (applied, message for the log).
    """
    if not hasattr(os, 'sched_setscheduler') or not Path('/proc/self/task').is_dir():
        return False, 'real-time scheduling is not available on this OS; normal priority'
    tids = [int(t) for t in os.listdir('/proc/self/task')]
    try:
        for tid in tids:
            os.sched_setscheduler(tid, os.SCHED_RR, os.sched_param(priority))
    except PermissionError:
        return False, (f'realtime_priority {priority} refused: it needs CAP_SYS_NICE or an '
                       'rtprio limit (ulimit -r, /etc/security/limits.conf); running at '
                       'normal priority')
    except OSError as exc:
        return False, f'realtime_priority {priority} refused ({exc}); running at normal priority'
    return True, f'real-time scheduling: SCHED_RR priority {priority} for {len(tids)} threads'


STACKS_SIGNAL = signal.SIGUSR1
"""The signal on which a node prints every thread's stack to stderr (its log) and runs on."""


class StopRequest:
    """SIGINT / SIGTERM as a flag that the spin loop reads between callbacks.

    Python's default SIGINT handler raises KeyboardInterrupt at whatever bytecode the main
    thread is running, so a Ctrl-C could cut a callback in half: the recorder's MCAP chunk
    then held a half-written record and the log could not be read back. Here a signal only
    sets :attr:`signum`; the callback that is running finishes, and the node is destroyed
    (recorder: final drain, summary section) after :func:`spin` returns.
    """

    def __init__(self) -> None:
        self.signum: int | None = None

    def __call__(self, signum: int, _frame: Any) -> None:
        self.signum = signum

    def install(self) -> StopRequest:
        """Take SIGINT and SIGTERM (main thread only); returns itself."""
        for sig in (signal.SIGINT, signal.SIGTERM):
            signal.signal(sig, self)
        return self


def init_ros(argv: list[str] | None, stop: StopRequest | None = None) -> StopRequest:
    """rclpy.init without rclpy's signal handlers, and a :class:`StopRequest` taking SIGINT
    and SIGTERM instead (rclpy's would shut the context down under a running callback or
    publish, then raise KeyboardInterrupt wherever the main thread was). ``stop``: one the
    caller installed earlier (before a slow start-up), kept with any signal it took."""
    from rclpy.signals import SignalHandlerOptions
    # a node stuck in C (the GIL held, or the main thread never back to its Python signal
    # handler) still prints every thread's stack on SIGUSR1: derg_run sends it before SIGKILL
    faulthandler.register(STACKS_SIGNAL, all_threads=True)
    rclpy.init(args=argv if argv is not None else sys.argv,
               signal_handler_options=SignalHandlerOptions.NO)
    return stop if stop is not None else StopRequest().install()


def spin(executor: Any, stop: StopRequest | None = None) -> None:
    """Spin until the context shuts down or ``stop`` is set. rclpy 7.1's EventsExecutor.spin()
    does not return on SIGINT, so it is spun in short slices that check both."""
    while rclpy.ok() and (stop is None or stop.signum is None):
        try:
            executor.spin_once(timeout_sec=0.1)
        except RuntimeError:
            if rclpy.ok():    # a callback torn down by the shutdown itself is not an error
                raise


def check_params_files(argv: list[str]) -> None:
    """Refuse, in one line, a ``--params-file`` that is missing, unreadable or not YAML
    (rcl would print its parser's internals and two lines of its own)."""
    args = list(argv)
    for k, arg in enumerate(args[:-1]):
        if arg == '--params-file':
            path = Path(args[k + 1])
            if not path.is_file():
                raise ConfigError(f'--params-file {path}: no such file')
            load_yaml(path)                   # one line with the line and column


ROS_OWN_PARAMETERS = frozenset({'use_sim_time', 'start_type_description_service'})
"""Parameters rclpy declares on every node itself."""


def unknown_parameters(node: Node) -> list[str]:
    """The parameters given to ``node`` (``-p``, ``--params-file`` under its name or
    ``/**``) that it never declared: a misspelt key would otherwise be silently ignored.
    rclpy keeps the overrides a node was started with in ``_parameter_overrides`` (no
    public accessor in rclpy 7.1)."""
    given = getattr(node, '_parameter_overrides', {}) or {}
    return sorted(k for k in given if k not in ROS_OWN_PARAMETERS and not node.has_parameter(k))


def declared_names(node: Node) -> str:
    """The parameters ``node`` declares, comma-separated (for refusal messages)."""
    names = sorted(n for n in node._parameters if n not in ROS_OWN_PARAMETERS)  # noqa: SLF001
    return ', '.join(names)


def run_node(make: Callable[[], Node], argv: list[str] | None = None) -> int:
    """The Jazzy main pattern on rclpy's EventsExecutor; a refused start exits 2.

    ``make`` builds the node and raises ConfigError, ValueError or ParameterException
    with a message naming the field when the configuration is wrong.
    """
    from rclpy.experimental import EventsExecutor

    try:
        check_params_files(sys.argv if argv is None else argv)
        stop = init_ros(argv)  # a signal lets the running callback finish (StopRequest)
    except ConfigError as exc:
        print(f'[FATAL] refusing to start: {exc}', file=sys.stderr)
        return 2
    except RuntimeError as exc:  # rcl refused the arguments (rclpy's RCLError)
        reason = re.sub(r', at [^,]*', '', str(exc).splitlines()[0])
        print(f'[FATAL] refusing to start: {reason}', file=sys.stderr)
        return 2
    node = None
    try:
        try:
            node = make()
            unknown = unknown_parameters(node)
            if unknown:
                raise ConfigError(f'unknown parameter{"s" if len(unknown) > 1 else ""} '
                                  f'{", ".join(unknown)} for {node.get_fully_qualified_name()}'
                                  f' (misspelt?); it declares {declared_names(node)}')
        except (ConfigError, ValueError, ParameterException) as exc:
            print(f'[FATAL] refusing to start: {exc}', file=sys.stderr)
            return 2
        executor = EventsExecutor()
        executor.add_node(node)
        for hosted in getattr(node, 'hosted_nodes', ()):   # derg_swarm's agents
            executor.add_node(hosted)
        if node.has_parameter('realtime_priority'):
            priority = node.get_parameter('realtime_priority').value
            if priority:
                applied, message = set_realtime_priority(priority)
                (node.get_logger().info if applied else node.get_logger().warning)(message)
        node.get_logger().info(READY)
        # what exists now (modules, the node, its parameters) lives as long as the process:
        # moved out of the collector's generations, a full collection no longer walks it
        # (the 500 Hz loop stalled up to 35-47 ms without this, 6-7 ms with it)
        gc.freeze()
        spin(executor, stop)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        for sig in (signal.SIGINT, signal.SIGTERM):     # a second Ctrl-C must not cut cleanup
            signal.signal(sig, signal.SIG_IGN)
        # the order rclpy's own handler had: the context first (no more deliveries to the
        # executor's listeners), then the nodes (the recorder's final drain still reads)
        limit = getattr(node, 'teardown_limit', TEARDOWN_LIMIT)    # the recorder: None
        if node is not None and stop.signum is not None:
            print(f'[INFO] {signal.Signals(stop.signum).name}: tearing down', file=sys.stderr,
                  flush=True)
        watchdog = None
        if limit is not None:
            watchdog = threading.Timer(limit, _teardown_hung, args=(limit,))
            watchdog.daemon = True
            watchdog.start()
            # a teardown stuck in C with the GIL held starves that timer: faulthandler's
            # own thread needs no GIL, prints every thread's stack and ends the process
            faulthandler.dump_traceback_later(limit + TEARDOWN_STACKS_AFTER, exit=True)
        rclpy.try_shutdown()
        if node is not None:
            node.destroy_node()
        if watchdog is not None:
            watchdog.cancel()
            faulthandler.cancel_dump_traceback_later()
    return 0


TEARDOWN_LIMIT = 5.0
"""Seconds the rclpy / Fast DDS teardown may take after a node has written everything
(its tick statistics) before the process ends without it; less than derg_run's 8 s grace,
after which it would be killed. A node whose teardown writes (the recorder's final drain)
sets ``teardown_limit = None``."""


TEARDOWN_STACKS_AFTER = 1.5
"""Seconds past :data:`TEARDOWN_LIMIT` after which a teardown that also starved the
watchdog thread (the GIL held in C) prints every thread's stack and exits 1."""


def _teardown_hung(limit: float) -> None:
    """The teardown of :func:`run_node` did not end in :data:`TEARDOWN_LIMIT` seconds (seen
    once in a full suite run: sim_world, after its tick statistics, until SIGKILL): say so
    and end the process, whose outputs are all written."""
    print(f'[WARN] rclpy / Fast DDS teardown still running after {limit:g} s; '
          'exiting without it', file=sys.stderr, flush=True)
    os._exit(0)


class CauseLog:
    """Log lines rate-limited per cause, so that a flood of one fault neither floods the log
    nor hides another fault (rclpy's own throttle is per call site, whatever the cause).

    The first line of a cause goes out at once; later ones at most once per ``period``
    seconds, each saying how many of that cause were held back since the last one.
    """

    def __init__(self, logger: Any, period: float = 1.0,
                 clock: Callable[[], float] = time.monotonic) -> None:
        self.logger = logger
        self.period = period
        self.clock = clock
        self._last: dict[str, float] = {}
        self._held: dict[str, int] = {}
        self.counts: dict[str, int] = {}
        """Every event per cause, logged or held back."""

    def _emit(self, level: str, cause: str, message: str) -> bool:
        self.counts[cause] = self.counts.get(cause, 0) + 1
        now = self.clock()
        if now - self._last.get(cause, -np.inf) < self.period:
            self._held[cause] = self._held.get(cause, 0) + 1
            return False
        held = self._held.pop(cause, 0)
        self._last[cause] = now
        if held:
            message += f' ({held} more of this kind in the last {self.period:g} s)'
        if level == 'warning':      # one call site per severity: rclpy keys its logging
            self.logger.warning(message)   # context by call site and refuses a change
        else:
            self.logger.info(message)
        return True

    def warning(self, cause: str, message: str) -> bool:
        """Log a warning of ``cause`` unless one was logged within ``period``."""
        return self._emit('warning', cause, message)

    def info(self, cause: str, message: str) -> bool:
        """Log an info line of ``cause`` unless one was logged within ``period``."""
        return self._emit('info', cause, message)


def guarded_newest(taken: list[bytes | None],
                   decode: Callable[[int, bytes], tuple[np.ndarray, float]], guard: Any,
                   now: float, log: CauseLog, what: str, names: list[str], *,
                   log_malformed: bool = True) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The newest message of each of N streams (``taken``, None where nothing came),
    decoded (``decode(k, data)``) and put through a
    :class:`~derg_ros.plausibility.ReferenceGuard` in one vectorised call (its point: the
    first 3 values). A message that does not decode is skipped (logged as malformed with
    ``log_malformed``, where no other node warns of it), a refusal logged by its cause (an
    older message than the last is just stale: counted, not logged). Returns the accepted
    (stream indices (M,), decoded values (M, D), stamps (M,))."""
    ks, values, stamps = [], [], []
    for k, data in enumerate(taken):
        if data is None:
            continue
        try:
            value, stamp = decode(k, data)
        except Exception as exc:               # noqa: BLE001 - rclpy raises its own types
            if log_malformed:
                log.warning(f'{what} malformed', f'{names[k]} {what} refused ({exc})')
            continue
        ks.append(k)
        values.append(value)
        stamps.append(stamp)
    if not ks:
        return np.zeros(0, int), np.zeros((0, 0)), np.zeros(0)
    ks_arr, values_arr, stamps_arr = np.array(ks), np.array(values), np.array(stamps)
    refused = guard.check_all(ks_arr, values_arr[:, :3], stamps_arr, now)
    for k, cause, message in refused:
        if cause != 'old stamp':
            log.warning(f'{what} {cause}', f'{names[k]} {what} refused ({message})')
    keep = ~np.isin(ks_arr, [k for k, _, _ in refused])
    return ks_arr[keep], values_arr[keep], stamps_arr[keep]


def tap_node(owner: Node) -> Node:
    """The helper node that holds ``owner``'s polled streams and is never spun.

    It is named ``<owner's name>_tap`` and sits in the owner's namespace, so ``__node``
    and ``__ns`` remaps carry over to it. It takes no global arguments and so cannot
    collide with the owner; :class:`PolledStream` resolves every topic on the owner,
    which applies the owner's topic remaps."""
    return Node(f'{owner.get_name()}_tap', namespace=owner.get_namespace(),
                use_global_arguments=False, start_parameter_services=False)


class PolledStream:
    """The newest message of a high-rate topic, taken when the consumer ticks.

    The subscription belongs to a helper node that no executor spins, so a 500 Hz stream
    costs no callback; :meth:`take` drains the reader (KEEP_LAST 1) and returns the newest
    serialized message, or None when nothing new arrived. This is how rclpy's own
    ``wait_for_message`` takes a message.
    """

    def __init__(self, owner: Node, tap: Node, msg_type: Any, topic: str, qos: Any) -> None:
        """``topic`` as ``owner`` names it: resolved on ``owner`` (its namespace and
        remaps), then subscribed on ``tap`` (:func:`tap_node`)."""
        self.topic = owner.resolve_topic_name(topic)
        self.sub = tap.create_subscription(msg_type, self.topic, _never, qos, raw=True)
        self.keep_one = qos.history == HistoryPolicy.KEEP_LAST and qos.depth == 1

    def take(self) -> bytes | None:
        """Newest serialized message since the last take, or None. A KEEP_LAST 1 reader
        holds at most one message, so one take empties it."""
        if self.keep_one:
            with self.sub.handle:
                got = self.sub.handle.take_message(self.sub.msg_type, True)
            return None if got is None else got[0]
        newest = None
        with self.sub.handle:
            while True:
                got = self.sub.handle.take_message(self.sub.msg_type, True)
                if got is None:
                    return newest
                newest = got[0]


    def take_all(self) -> list[tuple[bytes, int]]:
        """Every message since the last take (up to the reader's depth), with its
        receive time [ns]."""
        out = []
        with self.sub.handle:
            while True:
                got = self.sub.handle.take_message(self.sub.msg_type, True)
                if got is None:
                    return out
                info = got[1] or {}
                out.append((got[0], int(info.get('received_timestamp', 0))))


def _never(_msg: Any) -> None:  # pragma: no cover - a polled stream has no callback
    raise RuntimeError('a polled stream is never spun')
