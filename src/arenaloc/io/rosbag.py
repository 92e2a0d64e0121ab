"""ROS 1 and ROS 2 bags and MCAP files in (and out, for logs), through the ``rosbags`` library (no ROS needed).

Reading
-------
Which topic is which sensor is ``config.input.topics`` (stream name -> topic); unset, the
topics :func:`write_bag` writes: ``/imu``, ``/mag``, ``/<sensor>`` for each of
``config.tof.sensors`` and ``/ground_truth``. Messages used:

* ``sensor_msgs/Imu`` -> ``gyro`` (``angular_velocity``, rad/s) and ``accel``
  (``linear_acceleration``, m/s^2), columns x, y, z as the board's axes (``config.gyro.axis``
  says which is yaw: 2 for a REP-103 body frame). A first covariance element of -1 marks the
  vector as absent in that message (REP-145), so a bag can carry gyro and accelerometer readings
  taken at different times;
* ``sensor_msgs/MagneticField`` -> ``mag`` (T);
* ``sensor_msgs/Range`` -> a rangefinder (``range``, m), or ``sensor_msgs/LaserScan`` with the
  topic written ``TOPIC[k]`` -> beam ``k`` of the scan. These messages carry no signal strength
  or status: signal reads as inf (passes ``tof.min_signal_kcps``), status as
  ``tof.valid_status[0]``; a NaN or infinite range (REP-117) is a rejected reading;
* ground truth from ``geometry_msgs/PoseStamped``, ``nav_msgs/Odometry`` or, with the topic
  written ``tf:PARENT->CHILD``, the transforms on ``/tf`` from PARENT to CHILD.

Every reading is timed by its header stamp (the bag's receive time where a stamp is zero). The
log's rows are the distinct stamps of all messages used; each stream is a reading on its own rows.
Messages out of stamp order are sorted, topics the mapping does not use, missing optional topics
and topics of a type the mapping cannot use are listed in warnings (``SensorLog.meta["bag"]``,
printed by ``check_log``); a bag that cannot be read is a one-line :class:`InputError`.

Writing
-------
:func:`write_bag` writes a log as a ROS 2 bag (SQLite 3 or MCAP storage) or a single MCAP file,
in those messages: what other tools (and the tests) replay. ``sensor_msgs/Range`` holds a
float32 range and no signal or status: :func:`ros_representable` is the log as it survives that.
"""

from __future__ import annotations

import os
import tempfile
from collections.abc import Iterable, Iterator
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from ..errors import InputError
from ..log import GroundTruth, SensorLog, Stream
from .own import OutputKind

if TYPE_CHECKING:
    from ..config import EstimatorConfig

IMU, MAG, RANGE, SCAN = "sensor_msgs/msg/Imu", "sensor_msgs/msg/MagneticField", "sensor_msgs/msg/Range", \
    "sensor_msgs/msg/LaserScan"
POSE, ODOM, TF = "geometry_msgs/msg/PoseStamped", "nav_msgs/msg/Odometry", "tf2_msgs/msg/TFMessage"
GROUND_TRUTH_TYPES = (POSE, ODOM)
#: Frame ids :func:`write_bag` uses.
WORLD_FRAME, BODY_FRAME = "world", "base_link"


def require_rosbags(what: str) -> None:
    """An :class:`~arenaloc.errors.ArenalocError` naming ``what`` and the extra to install, unless
    the ``rosbags`` package imports: called before any work by whatever needs it."""
    try:
        import rosbags  # noqa: F401
    except ImportError:
        from ..errors import ArenalocError

        raise ArenalocError(f"{what} needs the 'rosbags' package: pip install 'arenaloc[ros]'") from None


def typestore():  # noqa: ANN201 - rosbags.typesys.store.Typestore
    """The ROS 2 (Humble) message definitions: every message here is a standard ROS 2 message."""
    from rosbags.typesys import Stores, get_typestore

    return get_typestore(Stores.ROS2_HUMBLE)


def default_topics(config: EstimatorConfig) -> dict[str, str]:
    """Stream name -> topic: ``config.input.topics`` over the defaults (``/imu``, ``/mag``, ``/<sensor>``, ``/ground_truth``)."""
    topics = {"imu": "/imu", "mag": "/mag", "ground_truth": "/ground_truth"}
    topics.update({s.stream: f"/{s.stream}" for s in config.tof.sensors})
    topics.update(config.input.topics)
    return topics


# ------------------------------------------------------------------------------------------ reading


@dataclass
class _Series:
    """Readings of one stream as they come off the bag: stamps [ns] and value rows."""

    stamps: list[int] = field(default_factory=list)
    values: list[tuple[float, ...]] = field(default_factory=list)

    def arrays(self) -> tuple[np.ndarray, np.ndarray]:
        return np.asarray(self.stamps, dtype=np.int64), np.asarray(self.values, dtype=float)


def _stamp_ns(msg: Any, receive_ns: int) -> int:
    stamp = msg.header.stamp
    ns = int(stamp.sec) * 1_000_000_000 + int(stamp.nanosec)
    return ns if ns != 0 else int(receive_ns)


def _quat_wxyz(q: Any) -> tuple[float, float, float, float]:
    return float(q.w), float(q.x), float(q.y), float(q.z)


def _beam(topic: str) -> tuple[str, int | None]:
    """``/scan[2]`` -> (``/scan``, 2); a plain topic -> (topic, None)."""
    if topic.endswith("]") and "[" in topic:
        base, index = topic[:-1].rsplit("[", 1)
        if index.isdigit():
            return base, int(index)
    return topic, None


def read_bag(path: str | Path, config: EstimatorConfig | None = None) -> SensorLog:
    """Read a ROS 1 bag, a ROS 2 bag (directory) or an MCAP file into a :class:`SensorLog`.

    Parameters
    ----------
    path : str or Path
        ``.bag`` file, ROS 2 bag directory (``metadata.yaml``), or ``.mcap`` file.
    config : EstimatorConfig, optional
        ``config.input.topics`` maps topics to streams; ``config.tof`` names the rangefinders and
        the status a Range reading counts as. Default: the shipped profile's.

    Raises
    ------
    InputError
        The bag cannot be read (one line naming it), or it has no IMU readings.
    """
    from ..config import default_config

    require_rosbags("reading a bag")
    path = Path(path)
    if not path.exists():
        raise InputError(path, "no such file")
    config = config if config is not None else default_config()
    topics = default_topics(config)
    # Each rangefinder's readings carry the first status code its own rules count as valid.
    status_ok = {spec.stream: float(config.tof.limits(spec).valid_status[0]) for spec in config.tof.sensors}
    warnings: list[str] = []
    try:
        series, seen = _collect(path, topics, status_ok, warnings)
    except InputError:
        raise
    except Exception as exc:  # noqa: BLE001 - rosbags raises many kinds; the contract is one line
        text = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        raise InputError(path, f"not a readable bag or MCAP file: {text[:160]}") from None
    used = {t for t in (_beam(v)[0] for v in topics.values())} | {"/tf", "/tf_static"}
    extra = sorted(f"{t} ({m})" for t, m in seen.items() if t not in used)
    if extra:
        warnings.append(f"{len(extra)} topic(s) not used: {', '.join(extra[:6])}" + (" ..." if len(extra) > 6 else ""))
    if "gyro" not in series or not series["gyro"].stamps:
        raise InputError(path, f"no sensor_msgs/Imu readings on {topics['imu']} (set input.topics.imu; topics: "
                               f"{', '.join(sorted(seen))[:160] or 'none'})")
    return _assemble(path, series, warnings)


def _collect(path: Path, topics: dict[str, str], status_ok: dict[str, float],
             warnings: list[str]) -> tuple[dict[str, _Series], dict[str, str]]:
    """Every usable reading by stream, and each topic's type, off the bag."""
    from rosbags.highlevel import AnyReader

    tf_pair = None
    gt_topic = topics.get("ground_truth", "")
    if gt_topic.startswith("tf:"):
        parent, _, child = gt_topic[3:].partition("->")
        tf_pair = (parent.strip().lstrip("/"), child.strip().lstrip("/"))
    by_topic: dict[str, list[tuple[str, int | None]]] = {}
    for stream, topic in topics.items():
        if stream == "ground_truth" and tf_pair is not None:
            continue
        base, beam = _beam(topic)
        by_topic.setdefault(base, []).append((stream, beam))
    expected = {
        "imu": (IMU,), "mag": (MAG,), "ground_truth": GROUND_TRUTH_TYPES,
    }
    series: dict[str, _Series] = {}
    with AnyReader([path], default_typestore=typestore()) as reader:
        seen = {c.topic: c.msgtype for c in reader.connections}
        wanted = []
        for topic, users in by_topic.items():
            if topic not in seen:
                for stream, _ in users:
                    what = "the IMU" if stream == "imu" else ("ground truth" if stream == "ground_truth" else stream)
                    if stream != "imu":
                        warnings.append(f"no topic {topic}: {what} absent")
                continue
            msgtype = seen[topic]
            usable = []
            for stream, beam in users:
                allowed = expected.get(stream, (SCAN,) if beam is not None else (RANGE, SCAN))
                if msgtype in allowed:
                    usable.append((stream, beam))
                else:
                    warnings.append(f"topic {topic} is {msgtype}, not {' or '.join(allowed)}: {stream} not read")
            by_topic[topic] = usable
            if usable:
                wanted += [c for c in reader.connections if c.topic == topic]
        if tf_pair is not None:
            wanted += [c for c in reader.connections if c.topic in ("/tf", "/tf_static") and c.msgtype == TF]
            if not any(c.topic in ("/tf", "/tf_static") for c in reader.connections):
                warnings.append("no /tf topic: ground truth absent")
        # An empty list would be every connection (rosbags' default): a bag of unmapped topics gives nothing.
        for con, receive_ns, raw in (reader.messages(connections=wanted) if wanted else ()):
            msg = reader.deserialize(raw, con.msgtype)
            if con.msgtype == TF:
                for tr in msg.transforms:
                    if (tr.header.frame_id.lstrip("/"), tr.child_frame_id.lstrip("/")) == tf_pair:
                        p, q = tr.transform.translation, tr.transform.rotation
                        s = series.setdefault("ground_truth", _Series())
                        s.stamps.append(_stamp_ns(tr, receive_ns))
                        s.values.append((float(p.x), float(p.y), float(p.z)) + _quat_wxyz(q))
                continue
            stamp = _stamp_ns(msg, receive_ns)
            for stream, beam in by_topic.get(con.topic, ()):
                row = _reading(stream, beam, con.msgtype, msg, status_ok)
                for name, values in row:
                    s = series.setdefault(name, _Series())
                    s.stamps.append(stamp)
                    s.values.append(values)
    return series, seen


def _reading(stream: str, beam: int | None, msgtype: str, msg: Any,
             status_ok: dict[str, float]) -> Iterator[tuple[str, tuple[float, ...]]]:
    """The (stream, values) readings one message gives the stream it is mapped to."""
    if stream == "imu" and msgtype == IMU:
        if msg.angular_velocity_covariance[0] != -1:
            w = msg.angular_velocity
            yield "gyro", (float(w.x), float(w.y), float(w.z))
        if msg.linear_acceleration_covariance[0] != -1:
            a = msg.linear_acceleration
            yield "accel", (float(a.x), float(a.y), float(a.z))
    elif stream == "mag" and msgtype == MAG:
        m = msg.magnetic_field
        yield "mag", (float(m.x), float(m.y), float(m.z))
    elif stream == "ground_truth" and msgtype in GROUND_TRUTH_TYPES:
        pose = msg.pose if msgtype == POSE else msg.pose.pose
        p = pose.position
        yield "ground_truth", (float(p.x), float(p.y), float(p.z)) + _quat_wxyz(pose.orientation)
    elif msgtype == RANGE and beam is None:
        yield stream, (float(msg.range), np.nan, np.inf, status_ok.get(stream, 0.0))
    elif msgtype == SCAN:
        k = 0 if beam is None else beam
        r = float(msg.ranges[k]) if k < len(msg.ranges) else np.nan
        yield stream, (r, np.nan, np.inf, status_ok.get(stream, 0.0))


def _assemble(path: Path, series: dict[str, _Series], warnings: list[str]) -> SensorLog:
    """Streams on the distinct stamps of all readings, each sorted by stamp."""
    arrays = {}
    for name, s in series.items():
        stamps, values = s.arrays()
        if stamps.size > 1 and np.any(np.diff(stamps) < 0):
            warnings.append(f"{int(np.sum(np.diff(stamps) < 0))} {name} message(s) out of stamp order (sorted)")
        order = np.argsort(stamps, kind="stable")
        arrays[name] = (stamps[order], values[order])
        repeated = int(np.sum(np.diff(stamps[order]) == 0)) if stamps.size > 1 else 0
        if repeated:  # one reading per stamp: a bag stamped at a coarse clock loses the rest
            warnings.append(f"{repeated} {name} message(s) repeat the stamp of the one before (of {stamps.size}): "
                            "only the last at each stamp is read (the header stamps are too coarse, or the "
                            "messages were recorded twice)")
    rows_ns = np.unique(np.concatenate([a[0] for a in arrays.values()]))
    t = rows_ns * 1e-9
    streams: dict[str, Stream] = {}
    ground_truth = None
    for name, (stamps, values) in arrays.items():
        rows = np.searchsorted(rows_ns, stamps)
        if name == "ground_truth":
            table = np.full((t.size, 7), np.nan)
            table[rows] = values
            ground_truth = GroundTruth(t, table[:, :3], table[:, 3:])
            continue
        # Two readings with one stamp: the later one stands (a reading per row).
        held = np.full((t.size, values.shape[1]), np.nan)
        mask = np.zeros(t.size, dtype=bool)
        held[rows], mask[rows] = values, True
        k = np.maximum.accumulate(np.where(mask, np.arange(t.size), -1))
        held = np.where((k >= 0)[:, None], held[np.clip(k, 0, None)], np.nan)
        streams[name] = Stream(name, t, held, mask)
    meta = {"format": "bag"}
    if warnings:
        meta["bag"] = "; ".join(warnings)
    return SensorLog(name=path.stem if path.is_file() else path.name, t_s=t, streams=streams,
                     ground_truth=ground_truth, source=path, meta=meta)


@dataclass(frozen=True)
class TopicInfo:
    """One topic of a bag, as ``arenaloc inspect`` lists it."""

    topic: str
    msgtype: str
    messages: int
    rate_hz: float
    use: str

    def to_dict(self) -> dict[str, Any]:
        """Plain values for JSON."""
        return {"topic": self.topic, "msgtype": self.msgtype, "messages": self.messages, "rate_hz": self.rate_hz,
                "use": self.use}


def is_bag(path: str | Path) -> bool:
    """Whether ``path`` is read by :func:`read_bag` (a ``.bag`` or ``.mcap`` file, or a ROS 2 bag directory)."""
    path = Path(path)
    return path.suffix.lower() in (".bag", ".mcap") or (path.is_dir() and (path / "metadata.yaml").exists())


def bag_topics(path: str | Path, config: EstimatorConfig) -> list[TopicInfo]:
    """Every topic of a bag: type, message count, mean rate over the bag, and what arenaloc reads from it."""
    from rosbags.highlevel import AnyReader

    require_rosbags("inspecting a bag")
    path = Path(path)
    if not path.exists():
        raise InputError(path, "no such file")
    topics = default_topics(config)
    uses: dict[str, list[str]] = {}
    for stream, topic in topics.items():
        base, beam = _beam(topic)
        if stream == "ground_truth" and topic.startswith("tf:"):
            base = "/tf"
        label = {"imu": "gyro + accel", "ground_truth": "ground truth"}.get(stream, stream)
        uses.setdefault(base, []).append(label if beam is None else f"{label} (beam {beam})")
    try:
        with AnyReader([path], default_typestore=typestore()) as reader:
            duration = max((reader.end_time - reader.start_time) * 1e-9, 1e-9)
            rows = []
            for c in sorted(reader.connections, key=lambda c: c.topic):
                rows.append(TopicInfo(c.topic, c.msgtype, int(c.msgcount), c.msgcount / duration,
                                      ", ".join(uses.get(c.topic, [])) or "not used"))
    except Exception as exc:  # noqa: BLE001 - one line, as read_bag
        text = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        raise InputError(path, f"not a readable bag or MCAP file: {text[:160]}") from None
    return rows


# ------------------------------------------------------------------------------------------ writing


def ros_representable(log: SensorLog, config: EstimatorConfig) -> SensorLog:
    """``log`` as it survives ``sensor_msgs/Range``: float32 ranges, no ambient, signal or status.

    A reading whose status is not valid becomes a NaN range (rejected either way); signal reads as
    inf and status as ``tof.valid_status[0]`` (:func:`read_bag`). Times are whole nanoseconds, as
    header stamps are. Other streams are unchanged.
    """
    streams = dict(log.streams)
    for spec in config.tof.sensors:
        s = log.streams.get(spec.stream)
        if s is None:
            continue
        codes = config.tof.limits(spec).valid_status
        ok = float(codes[0])
        v = s.values.copy()
        valid = np.isin(v[:, 3], codes)
        v[:, 0] = np.where(valid, v[:, 0].astype(np.float32).astype(float), np.nan)
        v[:, 1], v[:, 2], v[:, 3] = np.nan, np.inf, ok
        streams[spec.stream] = Stream(spec.stream, s.t_s, v, s.is_reading)
    if log.clock_s is not None and config.timing.use_sample_clock:
        # Header stamps are whole nanoseconds.
        return replace(log, streams=streams, clock_s=np.round(log.clock_s * 1e9).astype(np.int64) * 1e-9)
    return replace(log, streams=streams)


def _messages(log: SensorLog, config: EstimatorConfig, ts: Any) -> Iterator[tuple[str, str, int, Any]]:
    """``(topic, msgtype, stamp_ns, message)`` for every reading of ``log``, on the stamps of its physical time."""
    T = ts.types["builtin_interfaces/msg/Time"]
    H = ts.types["std_msgs/msg/Header"]
    V3 = ts.types["geometry_msgs/msg/Vector3"]
    Q = ts.types["geometry_msgs/msg/Quaternion"]
    topics = default_topics(config)
    clock = log.clock_s if (log.clock_s is not None and config.timing.use_sample_clock) else log.t_s

    def header(ns: int, frame: str) -> Any:
        return H(stamp=T(sec=int(ns // 1_000_000_000), nanosec=int(ns % 1_000_000_000)), frame_id=frame)

    def stamps(mask: np.ndarray) -> np.ndarray:
        return np.round(clock[mask] * 1e9).astype(np.int64)

    # One Imu message per row with a gyro or accelerometer reading; the absent one flagged (REP-145).
    gyro, accel = log.stream("gyro"), log.stream("accel")
    any_imu = gyro.is_reading | (accel.is_reading if accel is not None else False)
    cov_absent = np.array([-1.0] + [0.0] * 8)
    zero9 = np.zeros(9)
    Imu = ts.types[IMU]
    for i, ns in zip(np.flatnonzero(any_imu), stamps(any_imu)):
        has_g = bool(gyro.is_reading[i])
        has_a = accel is not None and bool(accel.is_reading[i])
        g = gyro.values[i] if has_g else np.zeros(3)
        a = accel.values[i] if has_a else np.zeros(3)
        yield topics["imu"], IMU, int(ns), Imu(
            header=header(ns, BODY_FRAME), orientation=Q(x=0.0, y=0.0, z=0.0, w=1.0),
            orientation_covariance=cov_absent.copy(),
            angular_velocity=V3(x=float(g[0]), y=float(g[1]), z=float(g[2])),
            angular_velocity_covariance=zero9.copy() if has_g else cov_absent.copy(),
            linear_acceleration=V3(x=float(a[0]), y=float(a[1]), z=float(a[2])),
            linear_acceleration_covariance=zero9.copy() if has_a else cov_absent.copy())
    mag = log.stream("mag")
    if mag is not None:
        Mag = ts.types[MAG]
        for v, ns in zip(mag.values[mag.is_reading], stamps(mag.is_reading)):
            yield topics["mag"], MAG, int(ns), Mag(header=header(ns, BODY_FRAME),
                                                   magnetic_field=V3(x=float(v[0]), y=float(v[1]), z=float(v[2])),
                                                   magnetic_field_covariance=np.zeros(9))
    Range = ts.types[RANGE]
    for spec in config.tof.sensors:
        s = log.stream(spec.stream)
        if s is None:
            continue
        limits = config.tof.limits(spec)
        valid = np.isin(s.values[:, 3], limits.valid_status)
        for v, ok, ns in zip(s.values[s.is_reading], valid[s.is_reading], stamps(s.is_reading)):
            yield topics[spec.stream], RANGE, int(ns), Range(
                header=header(ns, spec.stream), radiation_type=Range.INFRARED, field_of_view=0.47,
                min_range=float(limits.min_range_m), max_range=float(limits.max_range_m),
                range=float(v[0]) if ok else float("nan"))
    gt = log.ground_truth
    if gt is not None:
        Pose = ts.types[POSE]
        P = ts.types["geometry_msgs/msg/Pose"]
        Pt = ts.types["geometry_msgs/msg/Point"]
        every = np.ones(gt.t_s.size, dtype=bool)
        for p, q, ns in zip(gt.position_m, gt.quaternion_wxyz, stamps(every)):
            yield topics["ground_truth"], POSE, int(ns), Pose(
                header=header(ns, WORLD_FRAME),
                pose=P(position=Pt(x=float(p[0]), y=float(p[1]), z=float(p[2])),
                       orientation=Q(w=float(q[0]), x=float(q[1]), y=float(q[2]), z=float(q[3]))))


def write_bag(log: SensorLog, path: str | Path, config: EstimatorConfig | None = None,
              storage: str = "sqlite3") -> Path:
    """Write ``log`` as ROS 2 messages (see the module docstring) into a bag or an MCAP file.

    Parameters
    ----------
    storage : {"sqlite3", "mcap", "mcap-file"}
        A ROS 2 bag directory with SQLite 3 or MCAP storage, or one ``.mcap`` file at ``path``.
    """
    from ..config import default_config

    require_rosbags("writing a bag")
    config = config if config is not None else default_config()
    ts = typestore()
    return write_messages(path, sorted(_messages(log, config, ts), key=lambda m: m[2]), ts, storage)


#: Where :func:`write_messages` can put messages.
STORAGES = ("sqlite3", "mcap", "mcap-file")
#: The bag's custom data entry that marks it as arenaloc's (in metadata.yaml and in the MCAP file).
OWN_MARK = ("written_by", "arenaloc")
#: The end of an MCAP file searched for :data:`OWN_MARK` (its metadata record comes before the summary).
_MARK_TAIL_BYTES = 4 << 20
_MCAP_MAGIC = b"\x89MCAP0\r\n"


def is_own_output(path: str | Path) -> bool:
    """Whether ``path`` is a bag folder or an MCAP file that :func:`write_messages` wrote (and so
    may replace): marked with :data:`OWN_MARK`, a folder holding nothing but the bag's files."""
    path = Path(path)
    key, value = OWN_MARK
    if path.is_dir():
        meta = path / "metadata.yaml"
        if not meta.is_file():
            return False
        if any(f.name != "metadata.yaml" and f.suffix not in (".db3", ".mcap", ".db3-shm", ".db3-wal")
               for f in path.iterdir()):
            return False
        text = meta.read_text(errors="replace")
        return f"{key}: {value}" in text
    if not path.is_file():
        return False
    with path.open("rb") as fh:
        if fh.read(len(_MCAP_MAGIC)) != _MCAP_MAGIC:
            return False
        fh.seek(max(0, path.stat().st_size - _MARK_TAIL_BYTES))
        tail = fh.read()
    return key.encode() in tail and value.encode() in tail


#: A ROS 2 bag directory :func:`write_messages` wrote.
BAG = OutputKind("ROS 2 bag", is_own_output)
#: An MCAP file :func:`write_messages` wrote (storage ``mcap-file``).
MCAP_FILE = OutputKind("MCAP file", is_own_output)


def check_replaceable(path: str | Path, storage: str) -> None:
    """An :class:`~arenaloc.errors.OutputError` unless a bag (``storage``, as :func:`write_messages`
    takes it) may be written at ``path``: nothing there, or an earlier arenaloc output
    (:func:`is_own_output`) of the same form; called before any work."""
    from .atomic import replaceable_file, replaceable_folder

    if storage != "mcap-file":
        replaceable_folder(path, BAG)
    else:
        replaceable_file(path, MCAP_FILE)


def write_messages(path: str | Path, messages: Iterable[tuple[str, str, int, Any]], ts: Any,
                   storage: str = "sqlite3") -> Path:
    """Write ``(topic, msgtype, stamp_ns, message)`` tuples (in time order) as a ROS 2 bag directory
    (``sqlite3`` or ``mcap`` storage) or one ``.mcap`` file (``mcap-file``) at ``path``, atomically
    (:mod:`arenaloc.io.atomic`: an existing output is replaced only by a complete one, and only if
    it is arenaloc's own, :func:`check_replaceable`)."""
    from rosbags.rosbag2 import StoragePlugin, Writer

    from .atomic import atomic_folder, atomic_output

    if storage not in STORAGES:
        raise ValueError(f"storage must be one of {', '.join(STORAGES)}, got {storage!r}")
    path = Path(path)
    plugin = StoragePlugin.SQLITE3 if storage == "sqlite3" else StoragePlugin.MCAP

    def write(target: Path) -> None:
        import sqlite3

        from rosbags.rosbag2 import WriterError

        from ..errors import OutputError

        try:
            with Writer(target, version=9, storage_plugin=plugin) as writer:
                writer.set_custom_data(*OWN_MARK)  # what lets a later run replace it (is_own_output)
                connections: dict[str, Any] = {}
                for topic, msgtype, ns, msg in messages:
                    if topic not in connections:
                        connections[topic] = writer.add_connection(topic, msgtype, typestore=ts)
                    writer.write(connections[topic], ns, ts.serialize_cdr(msg, msgtype))
        except (sqlite3.Error, WriterError) as exc:  # a full disk in the bag's database: not an internal error
            cause = exc.__cause__ if isinstance(exc.__cause__, (OSError, sqlite3.Error)) else exc
            raise OutputError(path, f"cannot write it: {cause}") from None

    if storage != "mcap-file":
        with atomic_folder(path, BAG) as target:
            write(target)
        return path
    check_replaceable(path, storage)
    # One file: the bag writer makes a folder holding one .mcap; that file becomes the output.
    with atomic_output(path, MCAP_FILE) as tmp, tempfile.TemporaryDirectory(prefix=f".{path.name}.", dir=tmp.parent) as work:
        bag = Path(work) / "bag"
        write(bag)
        os.replace(next(bag.glob("*.mcap")), tmp)
    return path
