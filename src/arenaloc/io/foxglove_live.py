"""A Foxglove WebSocket server streaming the live estimate as a scene (``foxglove-sdk``; the ``[ros]`` extra).

Foxglove connects to ``ws://HOST:PORT`` (127.0.0.1:8765 by default: only this machine) and sees,
in frame ``world`` (the arena's), the topics a ``run --mcap`` file has where they mean the same,
in Foxglove's own message types:

* ``/arenaloc/pose`` -- ``foxglove.PoseInFrame``: x, y and the heading as a rotation about z, at
  every emitted pose;
* ``/tf`` -- ``foxglove.FrameTransforms``: ``world -> base_link`` with the pose;
* ``/arenaloc/covariance`` -- ``foxglove.SceneUpdate``: the 2-sigma ellipse of the position;
* ``/arenaloc/path`` -- ``foxglove.SceneUpdate``: the trajectory so far (at most
  :data:`PATH_POINTS` points, one per :data:`SCENE_PERIOD_S`);
* ``/arenaloc/walls`` -- ``foxglove.SceneUpdate``: the arena's walls (sent again every second,
  so that a client that connects later sees them);
* ``/arenaloc/tof/<sensor>/accepted`` and ``.../rejected`` -- ``foxglove.SceneUpdate``: each ToF
  reading, on the topic of the filter's verdict, shown for :data:`BEAM_LIFETIME_S`, as drawn
  by :func:`beam`: a line from the sensor on the pose just emitted along the beam's direction,
  as long as the reading's range corrected by the sensor's calibrated bias and scale (what the
  filter compared with the map, and the ``range`` of ``run --mcap``'s ``sensor_msgs/Range``: a
  sensor whose calibration is right ends on the wall), and a small cross where the first wall of
  the map along it is (as the sensor sees the walls, its ``wall_offsets`` applied; without the
  sensor-frame heading offset or the reading's latency that the filter's model adds). The gap
  between the line's end and the cross is about the innovation the verdict was on (the filter's
  is from the pose before the reading's update, this from the pose after it); a reading
  without a finite range (an invalid one) draws the cross only. A fixed-rate run (``--rate``) emits no pose per
  reading and draws no beams; with ``--lag`` the pose is the lagged one.

The scene (all but the pose and the transform) is sent at most every :data:`SCENE_PERIOD_S` of
the robot's time. Stamps: a robot's clock that counts from its start (below 1e9 s, which
Foxglove would show as 1970) is put on the wall clock, offset once at the first pose; a clock
in Unix time is kept. ``arenaloc/foxglove_live_layout.json`` (package data) is a layout for these
topics.
"""

from __future__ import annotations

import math
import time
from collections import deque
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np

from ..arena import Arena, ray_cast, sensor_walls
from ..errors import ArenalocError

if TYPE_CHECKING:
    from ..config import EstimatorConfig

POSE_CHANNEL = "/arenaloc/pose"
TF_CHANNEL = "/tf"
COVARIANCE_CHANNEL = "/arenaloc/covariance"
PATH_CHANNEL = "/arenaloc/path"
WALLS_CHANNEL = "/arenaloc/walls"
WORLD_FRAME = "world"
BODY_FRAME = "base_link"
DEFAULT_HOST, DEFAULT_PORT = "127.0.0.1", 8765
#: The error when ``--foxglove`` is asked for without the Foxglove SDK.
FOXGLOVE_MISSING = "--foxglove needs the 'foxglove-sdk' package: pip install 'arenaloc[ros]'"
#: Longest gap of the robot's time between two scene updates [s].
SCENE_PERIOD_S = 0.05
#: Robot's time between two sends of the walls [s].
WALLS_PERIOD_S = 1.0
#: Most points of the trajectory drawn.
PATH_POINTS = 3000
#: A robot's clock below this many seconds counts from its start, not from 1970 (2001-09-09).
UNIX_TIME_FROM_S = 1e9
#: How long a beam stays drawn [s] (the sensor's next beam on the same topic replaces it: Foxglove
#: keys an entity by topic and id, so its last accepted and last rejected beam may show together).
BEAM_LIFETIME_S = 0.3
#: Half the width of the cross drawn where the map says a beam ends [m].
MAP_END_CROSS_M = 0.03
#: Colours of a beam: accepted, rejected, and the cross at the map's end (RGBA).
ACCEPTED_RGBA = (0.95, 0.79, 0.30, 0.8)
REJECTED_RGBA = (0.92, 0.34, 0.34, 0.8)
MAP_END_RGBA = (1.0, 1.0, 1.0, 0.9)
#: Sigmas of the position ellipse.
ELLIPSE_SIGMAS = 2.0
_ELLIPSE_POINTS = 48


def tof_topic(stream: str, accepted: bool) -> str:
    """The topic of one rangefinder's beams, by the filter's verdict (as in ``run --mcap``)."""
    return f"/arenaloc/tof/{stream}/{'accepted' if accepted else 'rejected'}"


@dataclass(frozen=True)
class Scene:
    """What the scene draws besides the pose: the arena's walls (W, 4), each rangefinder's
    stream name, beam angle [rad] and lever arm [m], and the walls as each rangefinder sees them
    (S, W, 4; :func:`arenaloc.arena.sensor_walls`), where its beam's map end is found (None:
    ``walls`` for every one)."""

    walls: np.ndarray
    sensors: tuple[tuple[str, float, float, float], ...]
    beam_walls: np.ndarray | None = None

    @classmethod
    def of(cls, config: EstimatorConfig, arena: Arena) -> Scene:
        """The scene of ``config``'s rangefinders in ``arena``."""
        walls = np.asarray(arena.walls, dtype=float)
        sensors = config.tof.sensors
        return cls(walls, tuple((s.stream, math.radians(s.angle_deg), s.lever_x_m, s.lever_y_m) for s in sensors),
                   sensor_walls(walls, config.arena, sensors))

    def walls_of(self, sensor: int) -> np.ndarray:
        """The walls (W, 4) as rangefinder ``sensor`` (its index in :attr:`sensors`) sees them."""
        return self.walls if self.beam_walls is None else self.beam_walls[sensor]


@dataclass(frozen=True)
class Beam:
    """One ToF reading in the world frame (:func:`beam`).

    Attributes
    ----------
    origin : tuple of 2 floats
        The sensor, on the pose [m].
    direction_rad : float
        The beam's direction in the world frame.
    end : tuple of 2 floats, or None
        ``origin`` plus the reading's range along the beam; None for a range that is not finite,
        or negative.
    map_end : tuple of 2 floats, or None
        The first wall of the map along the beam; None when the beam meets none.
    """

    origin: tuple[float, float]
    direction_rad: float
    end: tuple[float, float] | None
    map_end: tuple[float, float] | None


def beam(walls: np.ndarray, x_m: float, y_m: float, yaw_rad: float, angle_rad: float, lever_x_m: float,
         lever_y_m: float, range_m: float) -> Beam:
    """The beam of a rangefinder at ``angle_rad`` and lever arm (``lever_x_m``, ``lever_y_m``) on
    the robot at (``x_m``, ``y_m``, ``yaw_rad``) that read ``range_m``, and where it meets ``walls`` (W, 4).

    The beam is drawn as long as the reading, wherever the map ends it: the two ends differ by
    what the filter's verdict was on (module docstring).
    """
    c, s = math.cos(yaw_rad), math.sin(yaw_rad)
    ox, oy = x_m + c * lever_x_m - s * lever_y_m, y_m + s * lever_x_m + c * lever_y_m
    theta = yaw_rad + angle_rad
    ux, uy = math.cos(theta), math.sin(theta)
    hit = ray_cast(walls, ox, oy, theta).range_m
    end = (ox + range_m * ux, oy + range_m * uy) if math.isfinite(range_m) and range_m >= 0 else None
    map_end = (ox + hit * ux, oy + hit * uy) if math.isfinite(hit) else None
    return Beam((ox, oy), theta, end, map_end)


def _cross(centre: tuple[float, float], direction_rad: float, half_m: float = MAP_END_CROSS_M) -> np.ndarray:
    """(4, 2) ends of the two strokes of a cross at ``centre``, at 45 degrees to the beam: never
    along a wall the beam meets, where a stroke would hide in the wall's line."""
    strokes = []
    for a in (direction_rad + math.pi / 4, direction_rad - math.pi / 4):
        d = np.array([math.cos(a), math.sin(a)]) * half_m
        strokes += [np.asarray(centre) - d, np.asarray(centre) + d]
    return np.array(strokes)


def require_foxglove() -> None:
    """An :class:`ArenalocError` unless the Foxglove SDK (the ``[ros]`` extra) is installed; found
    without importing it, so that ``live --foxglove`` says so before it opens its source."""
    from importlib.util import find_spec

    if find_spec("foxglove") is None:
        raise ArenalocError(FOXGLOVE_MISSING)


def parse_host_port(text: str | None) -> tuple[str, int]:
    """``"HOST:PORT"``, ``":PORT"``, ``"HOST"`` or None -> ``(host, port)``, defaulting to 127.0.0.1:8765."""
    if not text:
        return DEFAULT_HOST, DEFAULT_PORT
    host, sep, port = text.rpartition(":")
    if not sep:
        return text, DEFAULT_PORT
    if not port.isdigit() or not 0 <= int(port) <= 65535:
        raise ArenalocError(f"--foxglove {text!r}: expected HOST:PORT with a port 0-65535")
    return host or DEFAULT_HOST, int(port)


def _stamp(t_s: float) -> Any:
    from foxglove.messages import Timestamp

    ns = int(round(t_s * 1e9))
    return Timestamp(sec=ns // 1_000_000_000, nsec=ns % 1_000_000_000)


def _planar_pose(x_m: float, y_m: float, yaw_rad: float) -> Any:
    from foxglove.messages import Pose, Quaternion, Vector3

    return Pose(position=Vector3(x=float(x_m), y=float(y_m), z=0.0),
                orientation=Quaternion(x=0.0, y=0.0, z=math.sin(yaw_rad / 2), w=math.cos(yaw_rad / 2)))


def pose_message(t_s: float, x_m: float, y_m: float, yaw_rad: float) -> Any:
    """The ``foxglove.PoseInFrame`` of one planar pose stamped ``t_s`` seconds."""
    from foxglove.messages import PoseInFrame

    return PoseInFrame(timestamp=_stamp(t_s), frame_id=WORLD_FRAME, pose=_planar_pose(x_m, y_m, yaw_rad))


def ellipse_points(x_m: float, y_m: float, cov_xy: np.ndarray, sigmas: float = ELLIPSE_SIGMAS,
                   n: int = _ELLIPSE_POINTS) -> np.ndarray:
    """(n, 2) points of the ``sigmas`` ellipse of a position with covariance ``cov_xy`` (2, 2)."""
    w, v = np.linalg.eigh(0.5 * (cov_xy + cov_xy.T))
    a = np.linspace(0.0, 2.0 * math.pi, n, endpoint=False)
    unit = np.column_stack([np.cos(a), np.sin(a)]) * (sigmas * np.sqrt(np.clip(w, 0.0, None)))
    return np.array([x_m, y_m]) + unit @ v.T


def _line(kind: Any, points: np.ndarray, rgba: tuple[float, float, float, float], thickness: float = 2.0) -> Any:
    """One line primitive through ``points`` (N, 2), ``thickness`` in pixels."""
    from foxglove.messages import Color, LinePrimitive, Point3

    return LinePrimitive(type=kind, thickness=thickness, scale_invariant=True,
                         points=[Point3(x=float(px), y=float(py), z=0.0) for px, py in points],
                         color=Color(r=rgba[0], g=rgba[1], b=rgba[2], a=rgba[3]))


def _entity(t_s: float, entity: str, lines: list[Any], lifetime_s: float = 0.0) -> Any:
    """A ``foxglove.SceneUpdate`` of one entity of line primitives, shown until replaced
    (``lifetime_s`` 0) or for ``lifetime_s``."""
    from foxglove.messages import Duration, SceneEntity, SceneUpdate

    life = int(round(lifetime_s * 1e9))
    return SceneUpdate(entities=[SceneEntity(timestamp=_stamp(t_s), frame_id=WORLD_FRAME, id=entity, lines=lines,
                                             lifetime=Duration(sec=life // 1_000_000_000, nsec=life % 1_000_000_000))])


def _lines(t_s: float, entity: str, kind: Any, points: np.ndarray, rgba: tuple[float, float, float, float],
           thickness: float = 2.0, lifetime_s: float = 0.0) -> Any:
    """A ``foxglove.SceneUpdate`` of one entity: one line primitive through ``points`` (N, 2)."""
    return _entity(t_s, entity, [_line(kind, points, rgba, thickness)], lifetime_s)


class FoxgloveServer:
    """A running Foxglove WebSocket server with the live scene's channels (module docstring); stop
    it with :meth:`close` (or ``with``).

    Parameters
    ----------
    host, port : str, int
        Where to listen (port 0: any free port, see :attr:`port`).
    scene : Scene, optional
        The walls and rangefinders to draw; without it, only the pose and the transform are sent.
    """

    def __init__(self, host: str = DEFAULT_HOST, port: int = DEFAULT_PORT, scene: Scene | None = None) -> None:
        try:
            import foxglove
            from foxglove.channels import FrameTransformsChannel, PoseInFrameChannel, SceneUpdateChannel
        except ImportError:  # pragma: no cover - the [ros] extra is in dev
            raise ArenalocError(FOXGLOVE_MISSING) from None
        # A context of its own: two servers in one process do not share channels.
        self._context = foxglove.Context()
        try:
            self._server = foxglove.start_server(name="arenaloc", host=host, port=port, context=self._context)
        except Exception as exc:  # noqa: BLE001 - an address in use, a bad host: one line
            raise ArenalocError(f"--foxglove {host}:{port}: cannot listen ({exc})") from None
        ctx = self._context
        self._pose = PoseInFrameChannel(POSE_CHANNEL, context=ctx)
        self._tf = FrameTransformsChannel(TF_CHANNEL, context=ctx)
        self._scene = scene
        self._offset_s: float | None = None
        self._next_scene_s = self._next_walls_s = -math.inf
        self._path: deque[tuple[float, float]] = deque(maxlen=PATH_POINTS)
        if scene is not None:
            self._covariance = SceneUpdateChannel(COVARIANCE_CHANNEL, context=ctx)
            self._path_channel = SceneUpdateChannel(PATH_CHANNEL, context=ctx)
            self._walls = SceneUpdateChannel(WALLS_CHANNEL, context=ctx)
            self._beams = {(name, ok): SceneUpdateChannel(tof_topic(name, ok), context=ctx)
                           for name, *_ in scene.sensors for ok in (True, False)}

    @property
    def port(self) -> int:
        """The port the server listens on."""
        return int(self._server.port)

    def stamp_s(self, t_s: float) -> float:
        """The stamp of robot time ``t_s`` (module docstring); the offset is fixed at the first call."""
        if self._offset_s is None:
            self._offset_s = time.time() - t_s if t_s < UNIX_TIME_FROM_S else 0.0
        return t_s + self._offset_s

    def publish_pose(self, t_s: float, x_m: float, y_m: float, yaw_rad: float, pose_cov: list[float] | None = None,
                     reading: str = "", verdict: str = "", range_m: float = math.nan) -> None:
        """Send one estimate (robot time ``t_s``) to the subscribed clients: the pose and the
        transform, and the scene when it is due; ``pose_cov`` is its (x, y, yaw) covariance
        (3x3, row-major), ``reading`` and ``verdict`` what was just applied and the filter's
        verdict, ``range_m`` that reading's range corrected by its sensor's bias and scale (the
        filter's ``z``; NaN: none, the beam is drawn without its line)."""
        from foxglove.messages import FrameTransform, FrameTransforms, Quaternion, Vector3

        stamp = self.stamp_s(t_s)
        log_time = int(round(stamp * 1e9))
        self._pose.log(pose_message(stamp, x_m, y_m, yaw_rad), log_time=log_time)
        self._tf.log(FrameTransforms(transforms=[FrameTransform(
            timestamp=_stamp(stamp), parent_frame_id=WORLD_FRAME, child_frame_id=BODY_FRAME,
            translation=Vector3(x=float(x_m), y=float(y_m), z=0.0),
            rotation=Quaternion(x=0.0, y=0.0, z=math.sin(yaw_rad / 2), w=math.cos(yaw_rad / 2)))]), log_time=log_time)
        if self._scene is not None:
            self._publish_scene(t_s, stamp, log_time, x_m, y_m, yaw_rad, pose_cov, reading, verdict, range_m)

    def _publish_scene(self, t_s: float, stamp: float, log_time: int, x_m: float, y_m: float, yaw_rad: float,
                       pose_cov: list[float] | None, reading: str, verdict: str, range_m: float) -> None:
        from foxglove.messages import LinePrimitiveLineType as Line

        scene = self._scene
        for k, (name, angle, lever_x, lever_y) in enumerate(scene.sensors):
            if name != reading:
                continue
            b = beam(scene.walls_of(k), x_m, y_m, yaw_rad, angle, lever_x, lever_y, range_m)
            ok = verdict == "accepted"
            lines = []
            if b.end is not None:
                lines.append(_line(Line.LineList, np.array([b.origin, b.end]), ACCEPTED_RGBA if ok else REJECTED_RGBA))
            if b.map_end is not None:
                lines.append(_line(Line.LineList, _cross(b.map_end, b.direction_rad), MAP_END_RGBA))
            if lines:
                self._beams[(name, ok)].log(_entity(stamp, name, lines, BEAM_LIFETIME_S), log_time=log_time)
            break
        if t_s < self._next_scene_s - SCENE_PERIOD_S:  # the robot's clock went back: start the periods again
            self._next_scene_s = self._next_walls_s = -math.inf
        if t_s < self._next_scene_s:
            return
        self._next_scene_s = t_s + SCENE_PERIOD_S
        self._path.append((x_m, y_m))
        self._path_channel.log(_lines(stamp, "path", Line.LineStrip, np.array(self._path), (0.18, 0.5, 0.93, 1.0)),
                               log_time=log_time)
        if pose_cov is not None and all(math.isfinite(v) for v in pose_cov):
            cov = np.array(pose_cov, dtype=float).reshape(3, 3)[:2, :2]
            self._covariance.log(_lines(stamp, "covariance", Line.LineLoop, ellipse_points(x_m, y_m, cov),
                                        (0.18, 0.5, 0.93, 0.6)), log_time=log_time)
        if t_s >= self._next_walls_s:
            self._next_walls_s = t_s + WALLS_PERIOD_S
            ends = scene.walls.reshape(-1, 2)
            self._walls.log(_lines(stamp, "walls", Line.LineList, ends, (0.8, 0.8, 0.8, 1.0), 3.0), log_time=log_time)

    def close(self) -> None:
        """Stop the server (clients are disconnected)."""
        self._server.stop()

    def __enter__(self) -> FoxgloveServer:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
