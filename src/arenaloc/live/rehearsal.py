"""A recorded log as the messages a robot would send: for ``replay:`` sources and ``arenaloc send``.

The readings are exactly the batch runner's events (:func:`arenaloc.estimator.batch.events_from_log`,
same times, values and order), so a live run fed with them applies what ``arenaloc run``
applies. The first message is the start pose ``arenaloc run`` would choose
(:func:`arenaloc.estimator.batch.best_start`), at the log's first row time; ground truth follows
as ``gt`` messages at each row's time on the filter's clock.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..config import EstimatorConfig
from ..estimator.batch import best_start, events_from_log
from ..estimator.common import filter_times
from ..estimator.state import ACCEL, GYRO, MAG
from ..log import SensorLog
from .protocol import POSE, TRUTH, Message

_IMU_NAMES = {GYRO: "gyro", ACCEL: "accel", MAG: "mag"}


@dataclass(frozen=True)
class Rehearsal:
    """A log's messages in sending order.

    Attributes
    ----------
    messages : tuple of Message
        The start pose, then readings and ground truth in time order.
    duration_s : float
        Time from the first to the last message [s].
    """

    messages: tuple[Message, ...]
    duration_s: float


def rehearsal_from_log(log: SensorLog, config: EstimatorConfig, init: str = "gt", truth: bool = True) -> Rehearsal:
    """The messages that replay ``log`` (see the module docstring); ``init`` as for ``arenaloc run``."""
    chosen = best_start(log, config, init)
    pose, offset = chosen.pose, chosen.frame_yaw_offset_rad
    if chosen.blind:
        # The blind start's covariance is not on the wire; the pose alone starts a live filter.
        offset = 0.0
    events = events_from_log(log, config)
    rows_t = filter_times(log, config)
    names = [s.stream for s in config.tof.sensors]
    timed: list[tuple[float, int, Message]] = []
    for j in range(len(events)):
        k = int(events.kind[j])
        v = events.values[j]
        kind = _IMU_NAMES.get(k) or names[int(events.sensor[j])]
        vals = tuple(float(x) for x in (v[:3] if k in _IMU_NAMES else v))
        timed.append((float(events.t_s[j]), len(timed), Message(kind, float(events.t_s[j]), vals)))
    if truth and log.ground_truth is not None:
        gt = log.ground_truth
        block = np.hstack([gt.position_m, gt.quaternion_wxyz])
        for t, row in zip(rows_t, block):
            timed.append((float(t), len(timed), Message(TRUTH, float(t), tuple(float(x) for x in row))))
    timed.sort(key=lambda item: (item[0], item[1]))
    t0 = float(rows_t[0])
    start = Message(POSE, t0, (float(pose[0]), float(pose[1]), float(pose[2]), float(offset)))
    messages = (start,) + tuple(m for _, _, m in timed)
    return Rehearsal(messages, float(messages[-1].t_s - t0))
