"""The decoded streams of a graph run's MCAP log, read in one pass in bounded memory:
each topic's messages are decoded in batches of :data:`BATCH`, checked (anyone on the domain
may have published on the recorded topics) and kept at most once a summary period, with
each topic's arrival figures. :mod:`derg_ros.tools.log_summary` turns them into a
SimResult."""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from derg_msgs_py import (
    CLEARANCE_TOPIC,
    MOTORS_TOPIC,
    WAND_TOPIC,
    body_frame,
    diagnostics_topic,
    goal_topic,
    neighbours_topic,
    odom_topic,
    pv_topic,
    radio_odom_topic,
    radio_pv_topic,
)
from derg_msgs_py.codecs import (
    CLEARANCE_FIELDS,
    DIAGNOSTIC_FIELDS,
    NEIGHBOUR_FIELDS,
)
from derg_msgs_py.fixed_layout import odometry_codec, pose_codec
from derg_msgs_py.mcap_read import read_log_batches
from derg_msgs_py.multiarray_cdr import multiarray_batches
from derg_msgs_py.stream_codecs import (
    decode_odometry,
    decode_reference,
    references_from_pose_rows,
    states_from_odometry_rows,
)
from derg_ros.config.scenario import Scenario
from derg_ros.core.derg_step import DSM_COLUMNS
from derg_ros.core.model import POS, VEL
from derg_ros.core.plausibility import ABSURD_POSITION, VehicleTrack
from derg_ros.tools.log_buffers import (
    TRIM_EVERY,
    Gaps,
    Series,
    SkipCounter,
    TopicBatches,
    return_free_memory,
)

LOG_STAMP_TOLERANCE = 1.0
"""A header stamp more than this [s] from the recorder's receive time is not believed: such
odometry or p^v is skipped (counted), a goal or wand pose is placed at its receive time
(``ros2 topic pub`` stamps 0)."""
SUMMARY_MARGINS = tuple(DSM_COLUMNS)
"""The margins of the diagnostics the summary plots (SimResult's ``delta``)."""
SUMMARY_DIAGNOSTICS = (*SUMMARY_MARGINS, 'hold', 'silent_neighbour')
"""The diagnostics entries (:data:`~derg_msgs_py.codecs.DIAGNOSTIC_FIELDS`) the summary
keeps: the margins it plots and the holds it lists."""


class LogStreams:
    """Every decoded stream of one run's log (:meth:`read`): per agent its odometry
    (``odometry``), p^v (``pv``), goals (``goals``) and diagnostics (``diagnostics``); the
    wand poses, motor voltages and sim_world's clearance windows; the neighbour data's age
    (``ages``), what was skipped (``skipped``) and each topic's arrivals (``topics``)."""

    def __init__(self, scenario: Scenario, period: float) -> None:
        self.ids = ids = [a.id for a in scenario.agents]
        n = len(ids)
        self.period = period
        self.skipped = SkipCounter()
        self.starts = scenario.initial_references()
        self.pv_codec = pose_codec()
        self.handlers: dict[str, Callable[[np.ndarray, list[bytes]], None]] = {}
        """Per decoded topic, what takes a batch (receive times [s], payloads)."""
        self.ages = Gaps()             # the neighbour data's age, in the same histogram
        self.odometry = [self._states_of(k) for k in range(n)]
        for i in ids:
            self.handlers[neighbours_topic(i)] = self._neighbours
        self.pv = [self._poses_of(pv_topic(i), restamp=False) for i in ids]
        for i in ids:
            self.handlers[radio_pv_topic(i)] = self.handlers[pv_topic(i)]
        self.goals = [self._poses_of(goal_topic(i), restamp=True) for i in ids]
        self.wand = self._poses_of(WAND_TOPIC, restamp=True)
        self.motors = self._arrays_of(MOTORS_TOPIC, 4 * n, period)
        self.diagnostics = [self._arrays_of(
            diagnostics_topic(i), len(DIAGNOSTIC_FIELDS), period,
            [DIAGNOSTIC_FIELDS.index(f) for f in SUMMARY_DIAGNOSTICS]) for i in ids]
        self.clearance = self._arrays_of(CLEARANCE_TOPIC, len(CLEARANCE_FIELDS), 0.0)
        self.topics: dict[str, TopicBatches] = {}

    def read(self, path: str) -> None:
        """Every message of the log at ``path``, in one pass."""
        topics = self.topics
        for chunk, batch in enumerate(read_log_batches(path)):
            if chunk % TRIM_EVERY == TRIM_EVERY - 1:
                return_free_memory()
            for topic, (log_times, datas) in batch.items():
                entry = topics.get(topic)
                if entry is None:
                    entry = topics[topic] = TopicBatches(self.handlers.get(topic))
                entry.extend(log_times, datas)
        for entry in topics.values():
            entry.flush()

    def counts(self) -> dict[str, int]:
        """Messages the log held, per topic."""
        return {topic: entry.gaps.count for topic, entry in self.topics.items()}

    def _skip(self, topic: str, cause: str, count: int) -> None:
        for _ in range(count):
            self.skipped.skip(topic, cause)

    def _states_of(self, k: int) -> Series:
        """Agent k's odometry (and its radio-rate copies): decoded, finite, sane, timely
        and on the one track sim_world flew."""
        topic, codec = odom_topic(self.ids[k]), odometry_codec(body_frame(self.ids[k]))
        series, track = Series(12, self.period, 'first'), VehicleTrack(self.starts[k, :3])

        def flush(received: np.ndarray, datas: list[bytes]) -> None:
            values, stamps, matched = codec.decode_batch(datas)
            x, ok = states_from_odometry_rows(values)
            for j in np.flatnonzero(~matched):               # another layout: rclpy
                try:
                    x[j], stamps[j] = decode_odometry(datas[j], codec)
                    ok[j] = True
                except Exception:                           # noqa: BLE001
                    ok[j] = False
            self._skip(topic, 'not decodable (frame, quaternion or layout)', int((~ok).sum()))
            good = ok & np.isfinite(x).all(axis=1) & np.isfinite(stamps)
            self._skip(topic, 'not finite', int((ok & ~good).sum()))
            sane = good & (np.abs(np.nan_to_num(x[:, POS], nan=np.inf)).max(axis=1)
                           <= ABSURD_POSITION)
            self._skip(topic, f'absurd (|x| > {ABSURD_POSITION:g} m)', int((good & ~sane).sum()))
            timely = sane & (np.abs(np.nan_to_num(stamps, nan=np.inf) - received)
                             <= LOG_STAMP_TOLERANCE)
            self._skip(topic, 'stamp far from its receive time', int((sane & ~timely).sum()))
            x, stamps = x[timely], stamps[timely]
            order = np.argsort(stamps, kind='stable')
            x, stamps = x[order], stamps[order]
            # sim_world's flight is one continuous track from the spawn point: what leaves
            # it (a spoofed jump, a second source) disagrees with the flight
            flown = track.keep(stamps, x[:, POS], np.linalg.norm(x[:, VEL], axis=-1))
            self._skip(topic, 'spoofed (leaves the one track sim_world flew)',
                       int((~flown).sum()))
            series.add(stamps[flown], x[flown])

        self.handlers[topic] = flush
        self.handlers[radio_odom_topic(self.ids[k])] = flush   # the radio-rate copies
        return series

    def _poses_of(self, topic: str, restamp: bool) -> Series:
        """References of a topic; a stamp far from its receive time is skipped, or, for
        commands (``restamp``: goals, wand poses), replaced by the receive time."""
        series, codec = Series(4, self.period, 'last'), self.pv_codec

        def flush(received: np.ndarray, datas: list[bytes]) -> None:
            values, stamps, matched = codec.decode_batch(datas)
            refs, ok = references_from_pose_rows(values)
            for j in np.flatnonzero(~matched):
                try:
                    refs[j], stamps[j] = decode_reference(datas[j], codec)
                    ok[j] = True
                except Exception:                           # noqa: BLE001
                    ok[j] = False
            # refused by the agent too (logged there)
            self._skip(topic, 'not decodable (frame, position or quaternion)',
                       int((~ok).sum()))
            far = ok & ~(np.abs(np.nan_to_num(stamps, nan=np.inf) - received)
                         <= LOG_STAMP_TOLERANCE)
            if restamp:
                self._skip(topic, 'restamped with its receive time', int(far.sum()))
                stamps = np.where(far, received, stamps)
                keep = ok
            else:
                self._skip(topic, 'stamp far from its receive time', int(far.sum()))
                keep = ok & ~far
            series.add(stamps[keep], refs[keep])

        self.handlers[topic] = flush
        return series

    def _arrays_of(self, topic: str, width: int, thin: float,
                   columns: list[int] | None = None) -> Series:
        """Float64MultiArray rows of exactly ``width`` values, stamped with their receive
        time, of which only ``columns`` are kept (all without it); the others are skipped
        and counted."""
        series = Series(width if columns is None else len(columns), thin, 'last')

        def flush(received: np.ndarray, datas: list[bytes]) -> None:
            rows = np.full((len(datas), width), np.nan)
            keep = np.zeros(len(datas), dtype=bool)
            for idx, values, _ in multiarray_batches(datas):
                if values is None:
                    self.skipped.skip(topic, 'not decodable')
                elif values.shape[1] != width:
                    self._skip(topic, f'{values.shape[1]} values, expected {width}', len(idx))
                else:
                    rows[idx], keep[idx] = values, True
            kept = rows[keep] if columns is None else rows[keep][:, columns]
            series.add(received[keep], kept)

        self.handlers[topic] = flush
        return series

    def _neighbours(self, received: np.ndarray, datas: list[bytes]) -> None:
        """The age of the neighbour data each agent received [s] (not judged here)."""
        for idx, values, dims in multiarray_batches(datas):
            width = dims[1] if len(dims) == 2 else len(NEIGHBOUR_FIELDS)
            if values is None or not width or values.shape[1] % width:
                continue                                    # skipped (not judged here)
            stamps = values.reshape(len(idx), -1, width)[:, :, 1]
            age = (received[idx][:, None] - stamps).ravel()
            age = age[np.isfinite(age) & (age >= 0.0)]
            self.ages.count += len(age)
            self.ages.add_values(age)
