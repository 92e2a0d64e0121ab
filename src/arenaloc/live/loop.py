"""The live loop: lines in, filter updates, poses out, everything recorded.

One thread does everything, in arrival order: parse the line (:mod:`~arenaloc.live.protocol`),
record it, turn a reading into the filter's event and add it to a
:class:`~arenaloc.estimator.history.LateTolerantEstimator` (late readings rewind the filter),
then emit the pose. Between batches of lines it checks for silent sensors, emits poses at the
fixed rate when one was asked for, and prints a status line to stderr every few seconds.

:attr:`LiveLocalizer.latest` is the pose query that never blocks the filter: it is one frozen
:class:`Pose` replaced (one reference assignment) after every update, safe to read from any thread.

A live run applies the events of :func:`arenaloc.estimator.batch.events_from_log` in the same
order when fed a log's readings in time order (see :mod:`~arenaloc.live.rehearsal`), so its
poses equal ``arenaloc run``'s estimates at the readings' times.
"""

from __future__ import annotations

import json
import math
import signal
import sys
import threading
import time
from collections import Counter
from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass, field
from json.encoder import encode_basestring_ascii as _quote
from typing import IO, Protocol, runtime_checkable

import numpy as np

from ..angles import wrap_deg, wrap_rad
from ..arena import Arena, ray_cast
from ..config import EstimatorConfig
from ..errors import ArenalocError
from ..estimator.common import initial_covariance
from ..estimator.filter import Estimator
from ..estimator.history import Arrival, LateTolerantEstimator, Reading
from ..estimator.rules import wrap_angle
from ..estimator.start import start_pose_problem
from ..estimator.state import ACCEL, GYRO, MAG, N_FILTER, N_STATES, REASON_NAMES, TOF, YAW
from ..jsonutil import json_ready
from .options import LiveOptions
from .protocol import POSE, Invalid, Message, parse_line
from .recording import Recorder, RecordingFiles
from .sources import Source

_IMU_KINDS = {"gyro": GYRO, "accel": ACCEL, "mag": MAG}
#: Flat indices of the (x, y, yaw) block in the filter's covariance, row-major.
_POSE_COV = np.array([i * N_FILTER + j for i in (0, 3, YAW) for j in (0, 3, YAW)])
#: Reason a valid message was not applied (besides the filter's own verdicts).
NOT_STARTED = "before start pose"
TIME_JUMP = "time jump"
#: Readings that agree on a new time (each within ``max_jump_s`` of the one before) before the
#: filter moves to it: one corrupted timestamp is never followed by others near it; a robot that
#: paused, or a clock that was set, goes on sending from the new time.
JUMP_CONFIRMATIONS = 3
#: How far after the newest reading the first reading after a time jump is put on the filter's clock [s].
JUMP_STEP_S = 1e-3
#: The answer to a ``pose`` line (docs/live_protocol.md): the robot stops repeating its pose.
STARTED = "started"


@dataclass(frozen=True)
class Pose:
    """One emitted estimate.

    Attributes
    ----------
    t_s : float
        Filter time of the estimate [s] (the reading's time, or the prediction time at a fixed rate).
    state : tuple of 8 floats
        ``[x, vx, ax, y, vy, ay, yaw, yaw_rate]`` (yaw wrapped to (-pi, pi], as a batch run reports it).
    covariance : ndarray (8, 8)
        Its covariance.
    diverging : bool
        The divergence detector's flag.
    reading : str
        What was just applied (``gyro``, ``tof2`` ...; ``rate`` for a fixed-rate pose).
    verdict : str
        The filter's verdict on it (``accepted`` or the reason it was not applied).
    arrival : str
        ``in order`` or ``rewound`` (:class:`arenaloc.estimator.history.Arrival`).
    """

    t_s: float
    state: tuple[float, ...]
    covariance: np.ndarray
    diverging: bool
    reading: str
    verdict: str
    arrival: str

    def to_dict(self) -> dict:
        """The JSON line: flat pose fields, the full state, the pose covariance (x, y, yaw; 3x3 row-major)."""
        s, P = self.state, self.covariance
        pose_cov = [float(P[i, j]) for i in (0, 3, YAW) for j in (0, 3, YAW)]  # as LiveLocalizer emits
        return {"type": "pose", "t_s": self.t_s, "x_m": s[0], "y_m": s[3], "yaw_rad": s[YAW],
                "state": list(s), "pose_cov": pose_cov, "diverging": self.diverging,
                "reading": self.reading, "verdict": self.verdict, "arrival": self.arrival}


class Sink(Protocol):
    """Where emitted records (pose and health dicts) go; :meth:`flush` ends each batch of lines."""

    def write(self, record: dict) -> None:
        """Send (or buffer) one record."""

    def flush(self) -> None:
        """Push buffered records out."""


@runtime_checkable
class LineSink(Sink, Protocol):
    """A sink of JSON text: also takes a record already serialized, one line with its newline."""

    def write_line(self, line: str) -> None:
        """Send (or buffer) one serialized record."""


@runtime_checkable
class BeamSink(Sink, Protocol):
    """A sink that draws the rangefinders' beams: it takes each pose record with the range of the
    ToF reading just applied, which the record (the JSON line's fields) does not carry."""

    def write_pose(self, record: dict, range_m: float) -> None:
        """Send one pose record; ``range_m`` is the ToF reading's range corrected by its sensor's
        bias and scale (the filter's ``z``), NaN after any other reading."""


class JsonLinesSink:
    """One JSON object per line on a text stream (standard output by default)."""

    def __init__(self, stream: IO[str] | None = None) -> None:
        self._stream = stream if stream is not None else sys.stdout

    def write(self, record: dict) -> None:
        """Write one line (buffered until :meth:`flush`, called after every batch of lines)."""
        self._stream.write(_json_line(record))

    def write_line(self, line: str) -> None:
        """Write one serialized record (a line)."""
        self._stream.write(line)

    def flush(self) -> None:
        """Flush the stream."""
        self._stream.flush()


class UdpSink:
    """One JSON object per datagram to ``udp://HOST:PORT``."""

    def __init__(self, host: str, port: int) -> None:
        import socket

        self._sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self._addr = (host, port)

    def write(self, record: dict) -> None:
        """Send one datagram (a full receive buffer drops it, as UDP does)."""
        self.write_line(_json_line(record))

    def write_line(self, line: str) -> None:
        """Send one serialized record as a datagram (dropped if the receive buffer is full)."""
        try:
            self._sock.sendto(line.encode(), self._addr)
        except OSError:
            pass

    def flush(self) -> None:
        """Nothing buffered: every record is its own datagram."""


class FoxgloveSink:
    """Poses to a Foxglove WebSocket server on ``ws://HOST:PORT``, with the scene of ``config``'s
    arena and rangefinders (see :mod:`arenaloc.io.foxglove_live`); other records are not sent.
    A :class:`BeamSink`: the live loop gives it each ToF reading's range for the beam.
    :meth:`close` stops it."""

    def __init__(self, host: str, port: int, config: EstimatorConfig | None = None, arena: Arena | None = None) -> None:
        from ..io.foxglove_live import FoxgloveServer, Scene

        scene = None
        if config is not None:
            scene = Scene.of(config, arena if arena is not None else Arena.from_config(config.arena))
        self.server = FoxgloveServer(host, port, scene)

    def write(self, record: dict) -> None:
        """Publish a pose record to the subscribed clients (without a range: a ToF reading's beam
        is drawn without its line, :meth:`write_pose` gives it)."""
        if record.get("type") == "pose":
            self.write_pose(record, math.nan)

    def write_pose(self, record: dict, range_m: float) -> None:
        """Publish a pose record, and the beam of its ToF reading to ``range_m`` (:class:`BeamSink`)."""
        self.server.publish_pose(record["t_s"], record["x_m"], record["y_m"], record["yaw_rad"],
                                 record.get("pose_cov"), record.get("reading", ""), record.get("verdict", ""),
                                 range_m)

    def flush(self) -> None:
        """Nothing buffered: the server sends each pose as it is published."""

    def close(self) -> None:
        """Stop the server."""
        self.server.close()


class ListSink:
    """Keeps the records in a list (for tests and embedding)."""

    def __init__(self) -> None:
        self.records: list[dict] = []

    def write(self, record: dict) -> None:
        """Append one record."""
        self.records.append(record)

    def flush(self) -> None:
        """Nothing to flush."""


def _wrapped_state(x: np.ndarray) -> list[float]:
    """The 8 reported states as floats, yaw wrapped to (-pi, pi] as a batch run reports it
    (:func:`arenaloc.estimator.rules.wrap_angle`, the rule of :func:`arenaloc.estimator.batch.wrap_yaw`:
    the same bits, so live and batch rows agree)."""
    state = x[:N_STATES].tolist()
    state[YAW] = float(wrap_angle(state[YAW]))
    return state


def _yaw_deg(yaw_rad: float) -> float:
    """A yaw as a person reads it: degrees in (-180, 180] (:func:`arenaloc.angles.wrap_deg`).
    Wrapped in radians first, because a pose line may give any finite yaw and the degrees of
    1e308 rad overflow to inf (then there is no angle left to wrap)."""
    return float(wrap_deg(np.degrees(wrap_rad(yaw_rad))))


def _pose_line(t_s: float, state: list[float], pose_cov: list[float], diverging: bool, reading: str,
               verdict: str, arrival: str) -> str | None:
    """The pose record's JSON line, exactly as ``json.dumps`` writes the record's dict, built by
    formatting (the dict and ``json.dumps`` were a third of the live loop's time per line); None
    when a number is not finite (then the dict goes through :func:`_json_line`, giving null).

    ``repr`` of a finite float is a valid JSON number and what ``json.dumps`` writes; of a
    non-finite one it is ``nan``/``inf``, hence the check for the letter n.
    """
    numbers = list(map(repr, state))
    nums = ", ".join(numbers)
    cov = ", ".join(map(repr, pose_cov))
    t = repr(t_s)
    if "n" in nums or "n" in cov or "n" in t:
        return None
    return (f'{{"type": "pose", "t_s": {t}, "x_m": {numbers[0]}, "y_m": {numbers[3]}, "yaw_rad": {numbers[YAW]}, '
            f'"state": [{nums}], "pose_cov": [{cov}], "diverging": {"true" if diverging else "false"}, '
            f'"reading": {_quote(reading)}, "verdict": {_quote(verdict)}, "arrival": {_quote(arrival)}}}\n')


def _json_line(record: dict) -> str:
    try:
        return json.dumps(record, allow_nan=False) + "\n"
    except ValueError:  # a non-finite number: null, never an invalid JSON token
        return json.dumps(json_ready(record)) + "\n"


@dataclass(frozen=True)
class LiveSummary:
    """What a live run did.

    Attributes
    ----------
    source : str
        The source's name.
    ended : str
        ``end of source`` or ``stopped`` (signal, or the caller's stop event).
    lines : int
        Lines received (including invalid ones; not blank or comment lines).
    messages : dict
        Valid messages by kind.
    invalid : dict
        Invalid lines by reason (:class:`arenaloc.live.protocol.Invalid` values).
    not_applied : dict
        Valid readings not applied, by reason (``too late``, ``before start pose``, ``time jump``).
    verdicts : dict
        The filter's verdict on applied readings: ``{reading: {verdict: count}}``.
    rewinds : int
        Late readings applied after a rewind; ``replayed`` readings re-applied for them.
    poses : int
        Poses emitted.
    latency_ms : dict
        Arrival-to-pose-emitted latency: ``median``, ``p99``, ``max`` [ms] (per-reading mode).
    wall_s : float
        Wall time of the run.
    recording : RecordingFiles or None
        The recording's files, when one was kept.
    """

    source: str
    ended: str
    lines: int
    messages: dict[str, int]
    invalid: dict[str, int]
    not_applied: dict[str, int]
    verdicts: dict[str, dict[str, int]]
    rewinds: int
    replayed: int
    poses: int
    latency_ms: dict[str, float]
    wall_s: float
    recording: RecordingFiles | None = None

    def to_dict(self) -> dict:
        """JSON-ready form (the ``summary`` record)."""
        rec = self.recording
        return {"type": "summary", "source": self.source, "ended": self.ended, "lines": self.lines,
                "messages": self.messages, "invalid": self.invalid, "not_applied": self.not_applied,
                "verdicts": self.verdicts, "rewinds": self.rewinds, "replayed": self.replayed, "poses": self.poses,
                "latency_ms": self.latency_ms, "wall_s": self.wall_s,
                "recording": None if rec is None else {"log": str(rec.log_path) if rec.log_path else None,
                                                       "estimates": str(rec.estimates_path) if rec.estimates_path else None,
                                                       "messages": rec.messages}}


@dataclass
class _Counts:
    lines: int = 0
    messages: Counter = field(default_factory=Counter)
    invalid: Counter = field(default_factory=Counter)
    not_applied: Counter = field(default_factory=Counter)
    verdicts: dict = field(default_factory=dict)
    rewinds: int = 0
    replayed: int = 0
    poses: int = 0
    jumps: int = 0


class LiveLocalizer:
    """The filter fed line by line (see the module docstring); :func:`run_live` drives it from a source.

    Parameters
    ----------
    config : EstimatorConfig
        The filter's config (ToF stream names map ``tofN`` messages to sensors).
    options : LiveOptions
        History, output rate, health thresholds, start pose.
    sinks : sequence of Sink
        Where pose and health records go.
    recorder : Recorder or None
        Records every valid message, and the estimate after every applied reading (rewritten
        from a late reading's time on when it rewinds the filter).
    reply : callable or None
        Sends a line back to the robot (:meth:`arenaloc.live.sources.Source.reply`): every
        ``pose`` line is answered ``AL1,started,<t_s>`` once the filter runs.
    """

    def __init__(self, config: EstimatorConfig, options: LiveOptions = LiveOptions(),
                 sinks: Sequence[Sink] = (), recorder: Recorder | None = None,
                 reply: Callable[[bytes], None] | None = None) -> None:
        self.config, self.options, self.sinks, self.recorder = config, options, list(sinks), recorder
        self._reply = reply
        #: Lines for a person watching (the status stream): waiting for a start pose, a time jump taken.
        self.notices: list[str] = []
        self._held: list[tuple[Message, Reading]] = []  # readings ahead of a time jump, not yet confirmed
        self._since_held = 0  # readings at the filter's time since the first held one
        self._pose_t: float | None = None  # the start pose message's time
        # The robot's clock minus the filter's: 0 until a time jump is taken. The filter's clock
        # runs on without the gap, so a pause is not predicted over (the robot is taken to have
        # waited where it was); what goes out is on the robot's clock again.
        self._offset = 0.0
        # Sinks that send JSON text take the pose line built without a dict (see _pose_line).
        self._line_sinks = [s for s in self.sinks if isinstance(s, LineSink)]
        # Beam sinks take the reading's range beside the record: in the record it would be in the JSON line.
        self._beam_sinks = [s for s in self.sinks if not isinstance(s, LineSink) and isinstance(s, BeamSink)]
        self._record_sinks = [s for s in self.sinks if not isinstance(s, (LineSink, BeamSink))]
        self._tof_index = {s.stream: i for i, s in enumerate(config.tof.sensors)}
        self.filter: LateTolerantEstimator | None = None
        self._latest: tuple | None = None
        self._counts = _Counts()
        self._latency_s: list[float] = []
        self._unflushed: list[float] = []  # arrival times of poses written but not yet flushed
        self._last_arrival: dict[str, float] = {}
        self._silent: set[str] = set()
        self._newest_wall: float | None = None
        self._next_rate_s: float | None = None
        self._pending_pose: tuple[float, ...] | None = None
        self._lagged_t = -math.inf  # time of the last pose emitted with --lag
        self._rewinding_from: float | None = None  # set while a rewind's first row is not recorded yet
        if options.start is not None:
            self._start(None, options.start)

    def _start(self, t0_s: float | None, pose: Sequence[float]) -> None:
        """Start the filter at ``pose`` (x, y, yaw[, frame yaw]) at ``t0_s`` (None: the first reading's time)."""
        self._pending_pose = tuple(float(v) for v in pose) + (0.0,) * (4 - len(pose))
        if t0_s is not None:
            x, y, yaw, frame = self._pending_pose
            # The filter keeps its angles as they start: one of 1e308 rad (a finite yaw a pose
            # line may give) would never turn, a turn being far below its resolution. Wrapped,
            # it is the same heading; a yaw in range is kept bit for bit.
            yaw, frame = float(wrap_rad(yaw)), float(wrap_rad(frame))
            try:
                est = Estimator(self.config, t0_s, (x, y, yaw), initial_covariance(self.config, blind=False),
                                frame_yaw_offset_rad=frame)
            except ValueError as exc:  # outside the arena, not finite
                raise ArenalocError(f"start pose ({x:g} m, {y:g} m, {math.degrees(yaw):g} deg): {exc}") from None
            self.filter = LateTolerantEstimator(est, self.options.history_s)

    def _answer(self, t_s: float) -> None:
        """Tell the robot its start pose arrived (it stops repeating it)."""
        if self._reply is not None:
            self._reply(f"AL1,{STARTED},{t_s!r}\n".encode("ascii"))

    def handle(self, arrival_s: float, raw: bytes) -> None:
        """Take one received line (``arrival_s`` on ``time.perf_counter``)."""
        parsed = parse_line(raw)
        if parsed is None:
            return
        c = self._counts
        c.lines += 1
        if isinstance(parsed, Invalid):
            c.invalid[parsed.value] += 1
            return
        c.messages[parsed.kind] += 1
        if self.recorder is not None:
            self.recorder.add(parsed)
        self._last_arrival[parsed.kind] = arrival_s
        if parsed.kind == POSE:
            if self.filter is None and self._pose_t is None:
                # An explicit start pose wins; the message gives the start time. The filter starts
                # at the first reading, so that a pose stamped long before it is not predicted over.
                if self._pending_pose is None:
                    if not self._pose_usable(parsed.values):
                        return
                    self._pending_pose = tuple(parsed.values) + (0.0,) * (4 - len(parsed.values))
                self._pose_t = parsed.t_s
            self._answer(parsed.t_s)
            return
        reading = self._reading(parsed)
        if reading is None:
            return
        if self._offset:
            reading = reading._replace(t_s=reading.t_s - self._offset)
        if self.filter is None:
            if self._pending_pose is None:
                c.not_applied[NOT_STARTED] += 1
                if c.not_applied[NOT_STARTED] == 1:
                    self.notices.append("live: readings are arriving but no start pose has: they are recorded, not "
                                        "applied, until a `pose` line comes (docs/live_protocol.md), or start with "
                                        "--init X,Y,YAW")
                return
            t0 = reading.t_s
            if self._pose_t is not None:
                if abs(reading.t_s - self._pose_t) <= self.options.max_jump_s:
                    t0 = min(self._pose_t, reading.t_s)
                else:
                    self.notices.append(f"live: the start pose is stamped {self._pose_t:.3f} s, "
                                        f"{reading.t_s - self._pose_t:+.3f} s from the first reading: the filter "
                                        f"starts at the reading's time")
            self._start(t0, self._pending_pose)
            self.notices.append(f"live: started at t = {t0:.3f} s from x {self._pending_pose[0]:+.3f} m, "
                                f"y {self._pending_pose[1]:+.3f} m, yaw {_yaw_deg(self._pending_pose[2]):+.1f} deg")
        newest = max(self.filter.newest_s, self.filter.estimator.t_s)
        if not newest - self.options.history_s - self.options.max_jump_s <= reading.t_s <= newest + self.options.max_jump_s:
            self._hold(parsed, reading, arrival_s)
            return
        if self._held:
            self._since_held += 1
            if self._since_held >= JUMP_CONFIRMATIONS:  # the filter's time goes on: the jump was corrupt
                c.not_applied[TIME_JUMP] += len(self._held)
                self._held.clear()
        self._apply(parsed, reading, arrival_s)

    def _pose_usable(self, values: Sequence[float]) -> bool:
        """Whether a ``pose`` message can start the filter: the rule ``--init X,Y,YAW`` follows
        (:func:`arenaloc.estimator.start.start_pose_problem`), so that a pose ``live`` refuses on
        the command line it does not take from the wire either; a notice (once per reason) if not."""
        problem = start_pose_problem(values, self.config)
        if problem is None:
            return True
        self._counts.not_applied["unusable start pose"] += 1
        x, y, yaw = values[:3]
        line = f"live: the start pose of a `pose` line, {x:g},{y:g},{yaw:g} (m, m, rad): {problem}: not used"
        if line not in self.notices:
            self.notices.append(line)
        return False

    def _hold(self, parsed: Message, reading: Reading, arrival_s: float) -> None:
        """Keep a reading far ahead of the filter's time; move the filter there once others agree."""
        held = self._held
        if held and not abs(reading.t_s - max(r.t_s for _, r in held)) <= self.options.max_jump_s:
            self._counts.not_applied[TIME_JUMP] += len(held)  # another jump: the first had no followers
            held.clear()
        if not held:
            self._since_held = 0
        held.append((parsed, reading))
        if len(held) < JUMP_CONFIRMATIONS:
            return
        first = min(r.t_s for _, r in held)
        # The first held reading comes one short step after the newest applied one.
        jump = first - max(self.filter.newest_s, self.filter.estimator.t_s) - JUMP_STEP_S
        self._offset += jump
        self.notices.append(f"live: the readings' time jumped {jump:+.3f} s (a pause, or the robot's clock was "
                            f"moved): going on from t = {first + self._offset - jump:.3f} s on the robot's clock, "
                            "from where the robot was")
        self._counts.jumps += 1
        for m, r in sorted(held, key=lambda item: item[1].key):
            self._apply(m, r._replace(t_s=r.t_s - jump), arrival_s)
        held.clear()

    def _apply(self, parsed: Message, reading: Reading, arrival_s: float) -> None:
        """Add a reading to the filter and emit what follows from it."""
        c = self._counts
        rec = self.recorder
        if rec is None:
            outcome = self.filter.add(reading)
        else:
            self._rewinding_from = reading.t_s + self._offset
            outcome = self.filter.add(reading, self._record_replayed)
            if outcome.arrival is Arrival.IN_ORDER and self.options.rate_hz is not None:
                self._record(reading.t_s)
        if outcome.arrival is Arrival.TOO_LATE:
            c.not_applied[outcome.arrival.value] += 1
            return
        if outcome.arrival is Arrival.REWOUND:
            c.rewinds += 1
            c.replayed += outcome.replayed
        diag = outcome.diagnostic
        verdict = REASON_NAMES[diag.reason] if diag is not None else "accepted"
        # The range the filter compared with the map (bias and scale applied), as `run --mcap` writes it.
        range_m = diag.z if diag is not None and diag.kind == TOF else math.nan
        per = c.verdicts.get(parsed.kind)
        if per is None:
            per = c.verdicts[parsed.kind] = Counter()
        per[verdict] += 1
        est = self.filter.estimator
        for event in est.health_events:
            self._emit({"type": "health", "event": event.reason_name, "t_s": event.t_s + self._offset,
                        "mean_nis": event.z})
        self._newest_wall = arrival_s
        if self.options.lag_s > 0:
            self._publish_lagged(parsed.kind, verdict, outcome.arrival.value,
                                 rec is not None and outcome.arrival is Arrival.IN_ORDER, range_m)
            self._unflushed.append(arrival_s)
        elif self.options.rate_hz is None:
            t = self.filter.newest_s
            # A rewind recorded its rows while replaying; an in-order reading's row is this pose.
            record = rec is not None and outcome.arrival is Arrival.IN_ORDER
            self._publish(t, parsed.kind, verdict, outcome.arrival.value, record, range_m=range_m)
            self._unflushed.append(arrival_s)

    def _publish_lagged(self, reading: str, verdict: str, arrival: str, record: bool, range_m: float) -> None:
        """Emit the pose ``lag_s`` behind the newest reading, once per new time (``--lag``)."""
        if record:
            self._record(self.filter.newest_s)
        found = self.filter.state_after(self.filter.newest_s - self.options.lag_s)
        if found is None or found[0] <= self._lagged_t:
            return
        self._lagged_t, snap = found
        self._publish(self._lagged_t, reading, verdict, arrival, at=(snap.x, snap.P), range_m=range_m)

    def _record_replayed(self, r: Reading) -> None:
        """During a rewind, after each re-applied reading: replace the recorded trajectory from
        the late reading's time on (first call) and record the state after ``r``."""
        if self._rewinding_from is not None:
            self.recorder.drop_estimates_from(self._rewinding_from)
            self._rewinding_from = None
        self._record(r.t_s)

    def _record(self, t_s: float) -> None:
        """Record the filter's estimate at ``t_s`` (the time of the reading just applied, on the filter's clock)."""
        x, P = self.filter.estimator.state_at(t_s)
        self.recorder.add_estimate(t_s + self._offset, _wrapped_state(x), P.diagonal()[:N_STATES])

    def _reading(self, m: Message) -> Reading | None:
        """The filter's event for a message; None for kinds the filter does not use."""
        kind = _IMU_KINDS.get(m.kind)
        if kind is not None:
            return Reading(m.t_s, kind, 0, (m.values[0], m.values[1], m.values[2], np.nan))
        sensor = self._tof_index.get(m.kind)
        if sensor is not None:
            return Reading(m.t_s, TOF, sensor, tuple(m.values))  # type: ignore[arg-type]
        return None

    def _publish(self, t_s: float, reading: str, verdict: str, arrival: str, record: bool = False,
                 at: tuple[np.ndarray, np.ndarray] | None = None, range_m: float = math.nan) -> None:
        """Emit the pose at ``t_s`` (the filter's, or the state ``at``) to the sinks and
        :attr:`latest` (and the recording, if ``record``); ``range_m`` (the ToF reading's, for
        :class:`BeamSink` sinks) is not in the record."""
        est = self.filter.estimator
        x, P = est.state_at(t_s) if at is None else at
        state = _wrapped_state(x)
        diverging = est.diverging
        t_s += self._offset  # out on the robot's clock
        # One reference assignment: a reader of `latest` on another thread sees this pose or the last.
        self._latest = (t_s, state, P, diverging, reading, verdict, arrival)
        self._counts.poses += 1
        if record:
            self.recorder.add_estimate(t_s, state, P.diagonal()[:N_STATES])
        if not self.sinks:
            return
        pose_cov = P.ravel()[_POSE_COV].tolist()
        line = _pose_line(t_s, state, pose_cov, diverging, reading, verdict, arrival) if self._line_sinks else None
        record = None
        if line is None or self._record_sinks or self._beam_sinks:
            record = {"type": "pose", "t_s": t_s, "x_m": state[0], "y_m": state[3], "yaw_rad": state[YAW],
                      "state": state, "pose_cov": pose_cov, "diverging": diverging,
                      "reading": reading, "verdict": verdict, "arrival": arrival}
        for sink in self._line_sinks:
            if line is not None:
                sink.write_line(line)
            else:
                sink.write(record)
        for sink in self._record_sinks:
            sink.write(record)
        for sink in self._beam_sinks:
            sink.write_pose(record, range_m)

    @property
    def latest(self) -> Pose | None:
        """The newest pose (None before the first): the query that never blocks the filter."""
        last = self._latest
        if last is None:
            return None
        t_s, state, P, diverging, reading, verdict, arrival = last
        return Pose(t_s, tuple(state), P[:N_STATES, :N_STATES], diverging, reading, verdict, arrival)

    def _emit(self, record: dict) -> None:
        for sink in self.sinks:
            sink.write(record)

    def flush(self) -> None:
        """End of a batch of lines: flush the sinks and the recording; the poses have now left,
        which is where their arrival-to-pose latency is measured."""
        for sink in self.sinks:
            sink.flush()
        if self._unflushed:
            now = time.perf_counter()
            self._latency_s.extend(now - a for a in self._unflushed)
            self._unflushed.clear()
        if self.recorder is not None:
            self.recorder.flush()

    def tick(self, now_s: float) -> None:
        """Periodic work between batches of lines: silent sensors, fixed-rate poses."""
        quiet = self.options.silent_after_s
        for kind, t in self._last_arrival.items():
            if kind == POSE:
                continue
            silent = now_s - t > quiet
            if silent and kind not in self._silent:
                self._silent.add(kind)
                self._emit({"type": "health", "event": "silent", "sensor": kind, "silent_s": now_s - t})
            elif not silent and kind in self._silent:
                self._silent.discard(kind)
                self._emit({"type": "health", "event": "resumed", "sensor": kind})
        rate = self.options.rate_hz
        if rate and self.filter is not None and self._newest_wall is not None:
            if self._next_rate_s is None or now_s >= self._next_rate_s:
                self._next_rate_s = now_s + 1.0 / rate
                # The robot's clock now: the newest reading's time plus the wall time since it came.
                t = self.filter.newest_s + (now_s - self._newest_wall)
                self._publish(t, "rate", "predicted", Arrival.IN_ORDER.value)

    @property
    def silent(self) -> frozenset[str]:
        """Sensors currently reported silent."""
        return frozenset(self._silent)

    def status_line(self) -> str:
        """One line for a person watching: counts, rewinds, invalid lines, silent sensors."""
        c = self._counts
        pose = self.latest
        where = (f"x {pose.state[0]:+.3f} m y {pose.state[3]:+.3f} m yaw {_yaw_deg(pose.state[YAW]):+.1f} deg"
                 if pose else "no pose yet")
        bad = sum(c.invalid.values())
        late = sum(c.not_applied.values())
        silent = ",".join(sorted(self._silent)) or "none"
        state = "diverging" if pose and pose.diverging else "ok"
        return (f"live: {c.lines} lines, {bad} invalid, {late} not applied, {c.rewinds} rewinds; "
                f"{where}; {state}; silent: {silent}")

    def summary(self, source: str, ended: str, wall_s: float, recording: RecordingFiles | None) -> LiveSummary:
        """The run's :class:`LiveSummary`."""
        c = self._counts
        not_applied = Counter(c.not_applied)
        if self._held:  # a jump no later reading confirmed
            not_applied[TIME_JUMP] += len(self._held)
        lat = np.array(self._latency_s) * 1e3
        latency = ({"median": float(np.median(lat)), "p99": float(np.percentile(lat, 99)), "max": float(lat.max())}
                   if lat.size else {})
        return LiveSummary(source, ended, c.lines, dict(c.messages), dict(c.invalid), dict(not_applied),
                           {k: dict(v) for k, v in c.verdicts.items()}, c.rewinds, c.replayed, c.poses, latency,
                           wall_s, recording)


def warm_up(config: EstimatorConfig, start: Sequence[float] | None = None) -> None:
    """Compile (or load from numba's cache) the filter's kernels now, on a throwaway filter at
    ``start`` (x, y, yaw[, frame yaw]; default the arena's origin), which is checked on the way,
    and the ray cast of the live view's beams: compiled on the first reading instead, they would
    hold the loop for half a minute."""
    x, y, yaw, frame = (tuple(start) + (0.0,) * 4)[:4] if start is not None else (0.0, 0.0, 0.0, 0.0)
    try:
        first = Estimator(config, 0.0, (x, y, yaw), frame_yaw_offset_rad=frame)
    except ValueError as exc:
        raise ArenalocError(f"--init {x:g},{y:g},{math.degrees(yaw):g}: {exc}") from None
    est = LateTolerantEstimator(first, history_s=1.0)
    est.update_gyro(0.02, (0.0, 0.0, 0.0))
    est.update_accel(0.02, (0.0, 0.0, 9.8))
    est.update_mag(0.02, (0.0, 0.0, 0.0))
    for sensor in range(len(config.tof.sensors)):
        est.update_tof(0.01, sensor, 0.5, 5.0, 0.0)
    est.estimator.state_at(0.03)
    # The Foxglove view draws each beam to the map's wall with the filter's compiled ray cast.
    ray_cast(np.array([[-1.0, 1.0, 1.0, 1.0]]), 0.0, 0.0, 0.0)


def run_live(source: Source, config: EstimatorConfig, options: LiveOptions = LiveOptions(),
             sinks: Sequence[Sink] = (), recorder: Recorder | None = None, stop: threading.Event | None = None,
             status: IO[str] | None = None, localizer: LiveLocalizer | None = None) -> LiveSummary:
    """Run the live loop on ``source`` until it ends or ``stop`` is set; close the recording.

    Never raises for what arrives: invalid lines are counted by reason, late readings applied or
    counted, a silent source reported as such. The recording is finished (atomically) however
    the loop ends. ``localizer`` lets a caller keep a handle for :attr:`LiveLocalizer.latest`.
    """
    loc = localizer if localizer is not None else LiveLocalizer(config, options, sinks, recorder,
                                                                      getattr(source, "reply", None))
    stop = stop if stop is not None else threading.Event()
    started = time.perf_counter()
    next_status = started + options.status_every_s
    ended = "stopped"
    files = None
    try:
        while not stop.is_set():
            batch = source.read(options.poll_s)
            if batch is None:
                ended = "end of source"
                break
            for arrival_s, raw in batch:
                loc.handle(arrival_s, raw)
            if loc.notices and status is not None:
                status.write("".join(line + "\n" for line in loc.notices))
                status.flush()
            loc.notices.clear()
            now = time.perf_counter()
            loc.tick(now)
            loc.flush()
            if status is not None and options.status_every_s > 0 and now >= next_status:
                next_status = now + options.status_every_s
                status.write(loc.status_line() + "\n")
                status.flush()
    finally:
        source.close()
        if loc.recorder is not None:
            files = loc.recorder.close()
    return loc.summary(source.name, ended, time.perf_counter() - started, files)


@contextmanager
def stop_on_signals(stop: threading.Event) -> Iterator[threading.Event]:
    """Within the block, SIGINT (Ctrl-C) and SIGTERM set ``stop`` instead of killing the process,
    so the live loop finishes its recording; the previous handlers come back afterwards."""
    previous = {}
    # Only the main thread may set handlers; a session run on another thread stops by ``stop``.
    main = threading.current_thread() is threading.main_thread()
    for sig in (signal.SIGINT, signal.SIGTERM) if main else ():
        previous[sig] = signal.signal(sig, lambda *_: stop.set())
    try:
        yield stop
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, handler)
