"""From the MCAP log of a graph run to the same SimResult, summary.json and plots as derg_sim.

Time base: sim_world's odometry stamps (500 Hz). Scenario time 0 is the start of the goal
schedule (first goal stamp minus its scenario time) or of the wand path (first wand pose).
p^v, goals, wand poses, motor voltages and diagnostics are held (zero-order) onto that base.
"""

from __future__ import annotations

import numpy as np
from rclpy.serialization import deserialize_message

from derg_msgs_py import (
    MOTORS_TOPIC,
    WAND_TOPIC,
    body_frame,
    diagnostics_topic,
    goal_topic,
    neighbours_topic,
    odom_topic,
    pv_topic,
)
from derg_msgs_py.codecs import (
    DIAGNOSTIC_FIELDS,
    decode_odometry,
    decode_reference,
    neighbours_from_message,
    odometry_codec,
    pose_codec,
)
from derg_msgs_py.mcap_log import message_class, read_log
from derg_ros.model import mixer_matrix, wrench_from_voltages
from derg_ros.scenario import Scenario
from derg_ros.simulator import SimResult, pair_distances, tumbled_along
from derg_ros.teleop import formation_references


def _hold(times: np.ndarray, stamps: np.ndarray, values: np.ndarray,
          default: np.ndarray) -> np.ndarray:
    """Zero-order hold of (stamps, values) at ``times``; ``default`` before the first."""
    if len(stamps) == 0:
        return np.broadcast_to(default, (len(times),) + np.shape(default)).copy()
    order = np.argsort(stamps, kind='stable')
    stamps, values = np.asarray(stamps)[order], np.asarray(values)[order]
    idx = np.searchsorted(stamps, times, side='right') - 1
    out = values[np.clip(idx, 0, None)].copy()
    out[idx < 0] = default
    return out


def result_from_log(path: str, scenario: Scenario) -> tuple[SimResult, dict]:
    """SimResult of a recorded graph run, and counts of what the log held."""
    ids = [a.id for a in scenario.agents]
    n = len(ids)
    streams: dict[str, tuple[list, list]] = {}
    for topic, schema, _log_time, data in read_log(path):
        stamps, payloads = streams.setdefault(topic, ([], []))
        stamps.append(_log_time)
        payloads.append((schema, data))
    odom_codecs = [odometry_codec(body_frame(i)) for i in ids]
    pv_c = pose_codec()

    def decode_states(k: int) -> tuple[np.ndarray, np.ndarray]:
        decoded = [decode_odometry(data, odom_codecs[k])
                   for _, data in streams.get(odom_topic(ids[k]), ([], []))[1]]
        return (np.array([t for _, t in decoded]),
                np.array([x for x, _ in decoded]).reshape(-1, 12))

    def decode_poses(topic: str) -> tuple[np.ndarray, np.ndarray]:
        t, v = [], []
        for _, data in streams.get(topic, ([], []))[1]:
            try:
                ref, stamp = decode_reference(data, pv_c)
            except ValueError:
                continue          # refused by the agent too (logged there)
            t.append(stamp)
            v.append(ref)
        return np.array(t), np.array(v).reshape(-1, 4)

    states = [decode_states(k) for k in range(n)]
    if any(len(t) == 0 for t, _ in states):
        missing = [ids[k] for k, (t, _) in enumerate(states) if len(t) == 0]
        raise ValueError(f'{path}: no odometry of agents {missing} in the log')
    base = states[0][0]
    goals = [decode_poses(goal_topic(i)) for i in ids]
    wand_t, wand_v = decode_poses(WAND_TOPIC)
    if scenario.wand is not None and len(wand_t):
        t0 = wand_t.min()
    else:
        firsts = [g_t.min() - min(g.t for g in a.goals)
                  for (g_t, _), a in zip(goals, scenario.agents) if len(g_t) and a.goals]
        t0 = min(firsts) if firsts else base[0]
    keep = (base >= t0) & (base <= t0 + scenario.duration)
    times = base[keep]
    x = np.stack([_hold(times, t, xs, np.full(12, np.nan)) for t, xs in states], axis=1)
    start = scenario.initial_references()
    v = np.stack([_hold(times, *decode_poses(pv_topic(i)), start[k])
                  for k, i in enumerate(ids)], axis=1)
    if scenario.wand is not None:
        offsets = np.array([a.offset for a in scenario.agents])
        r_all = formation_references(wand_v, offsets, scenario.face_wand) if len(wand_t) else None
        r = np.stack([_hold(times, wand_t, r_all[:, k] if r_all is not None else [],
                            start[k]) for k in range(n)], axis=1)
    else:
        r = np.stack([_hold(times, g_t, g_v, start[k]) for k, (g_t, g_v) in enumerate(goals)],
                     axis=1)
    motors_t, motors_v = [], []
    for schema, data in streams.get(MOTORS_TOPIC, ([], []))[1]:
        msg = deserialize_message(data, message_class(schema))
        motors_v.append(np.asarray(msg.data).reshape(n, 4))
    motors_t = np.array(streams.get(MOTORS_TOPIC, ([], []))[0]) * 1e-9
    voltages = _hold(times, motors_t, np.array(motors_v).reshape(-1, n, 4),
                     np.full((n, 4), np.nan))
    thrust = wrench_from_voltages(voltages, mixer_matrix(scenario.vehicle))[..., 0]
    delta = {k: np.full((len(times), n), np.nan) for k in
             ('delta', 'delta_s', 'delta_w', 'delta_o', 'delta_a', 'delta_yaw')}
    held = np.zeros((len(times), n), dtype=bool)
    for k, i in enumerate(ids):
        topic_t, payloads = streams.get(diagnostics_topic(i), ([], []))
        if not payloads:
            continue
        rows = np.array([np.asarray(deserialize_message(d, message_class(s)).data)
                         for s, d in payloads])
        stamps = np.array(topic_t) * 1e-9
        for key in delta:
            col = DIAGNOSTIC_FIELDS.index(key)
            delta[key][:, k] = _hold(times, stamps, rows[:, col], np.nan)
        held[:, k] = _hold(times, stamps, rows[:, DIAGNOSTIC_FIELDS.index('hold')], 0.0) > 0
    unstable = tumbled_along(times, x)[-1] if len(times) else np.zeros(n, bool)
    result = SimResult(t=times - t0, x=x, v=v, r=r, voltages=voltages, thrust=thrust,
                       delta=delta, unstable=unstable, crashed=np.zeros(n, bool),
                       pair_distance=pair_distances(x[..., :3], scenario.agents_are_cylinders),
                       held=held)
    counts = {topic: len(s[0]) for topic, s in streams.items()}
    return result, counts


def neighbour_data_age(path: str, ids: list[int]) -> dict[str, float]:
    """How old the neighbour data was when it reached the recorder: receive time minus the
    stamp of each shared point [ms], p50 / p99 / max over every row of every
    ``/cf{i}/neighbours`` message. This is the graph's effective radio delay (the radio's
    own delay plus DDS and scheduling latency), the figure to give the offline twin."""
    topics = {neighbours_topic(i) for i in ids}
    ages = []
    for topic, schema, log_time, data in read_log(path):
        if topic not in topics:
            continue
        try:
            _, stamps, _ = neighbours_from_message(deserialize_message(data,
                                                                       message_class(schema)))
        except ValueError:
            continue
        ages.extend(log_time * 1e-9 - stamps)
    if not ages:
        return {}
    a = np.array(ages) * 1e3
    return {'rows': int(a.size), 'p50_ms': float(np.percentile(a, 50)),
            'p99_ms': float(np.percentile(a, 99)), 'max_ms': float(a.max())}
