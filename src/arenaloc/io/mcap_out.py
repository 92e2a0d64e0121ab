"""Estimates out as ROS 2 messages, in an MCAP file or a ROS 2 bag: what Foxglove, RViz and ``ros2 bag play`` open.

Topics (all standard ROS 2 messages), stamped with the run's one clock: the log's row time, as the
estimate's CSV, TUM and MAT files are (the filter may run on a log's rebuilt sample clock, whose
times drift from the rows' by a second over a minute; its readings are put on the row clock here):

* ``/arenaloc/pose`` -- ``geometry_msgs/PoseWithCovarianceStamped`` in frame ``world``: x, y and
  yaw with their covariance (x, y, yaw block of ``P``; zero where the run kept none);
* ``/arenaloc/odom`` -- ``nav_msgs/Odometry``: the same pose and the velocity and yaw rate, the
  twist in the body frame ``base_link`` (REP-105);
* ``/tf`` -- ``world -> base_link`` per row, and ``/tf_static`` ``base_link -> <sensor>`` per
  rangefinder (its lever arm and angle), so ranges are drawn where their beams are;
* ``/arenaloc/tof/<sensor>/accepted`` and ``.../rejected`` -- ``sensor_msgs/Range``: each reading
  the filter applied, and each it did not (gated, too oblique, turning, invalid ...), in the
  sensor's frame; ``range`` is the reading corrected by the sensor's calibrated bias and scale
  (the filter's z), the length ``live --foxglove`` draws the same topic's beam;
* ``/arenaloc/walls`` -- ``visualization_msgs/MarkerArray``: the arena's walls as one line list;
* ``/ground_truth`` -- ``geometry_msgs/PoseStamped`` where the log has ground truth, on the
  estimate's plane (z = 0, rotation about z by the truth's yaw), as ``<log>_groundtruth.tum``:
  ``evo_ape`` on either compares like with like; ``/ground_truth/raw`` keeps the motion-capture
  pose as measured (marker height, roll and pitch).

``arenaloc/foxglove_layout.json`` (package data) is a Foxglove layout for these topics (3D view, x/y
and ToF range plots).
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from ..arena import Arena
from ..estimator.state import ACCEPTED, TOF, VX, VY, X, Y, YAW, YAW_RATE
from .rosbag import BODY_FRAME, WORLD_FRAME, typestore, write_messages

if TYPE_CHECKING:
    from ..config import EstimatorConfig
    from ..estimator.batch import Estimate
    from ..log import SensorLog

POSE_TOPIC, ODOM_TOPIC, WALLS_TOPIC, GT_TOPIC = "/arenaloc/pose", "/arenaloc/odom", "/arenaloc/walls", "/ground_truth"
GT_RAW_TOPIC = "/ground_truth/raw"


def tof_topic(sensor: str, accepted: bool) -> str:
    """Topic of one rangefinder's accepted or rejected readings."""
    return f"/arenaloc/tof/{sensor}/{'accepted' if accepted else 'rejected'}"


class _Msgs:
    """Constructors of the ROS 2 messages used, from one typestore."""

    def __init__(self, ts: Any) -> None:
        self.ts = ts
        t = ts.types
        self.Time, self.Header = t["builtin_interfaces/msg/Time"], t["std_msgs/msg/Header"]
        self.Point, self.Quat, self.V3 = t["geometry_msgs/msg/Point"], t["geometry_msgs/msg/Quaternion"], \
            t["geometry_msgs/msg/Vector3"]
        self.Pose, self.PwC = t["geometry_msgs/msg/Pose"], t["geometry_msgs/msg/PoseWithCovariance"]
        self.PwCS = t["geometry_msgs/msg/PoseWithCovarianceStamped"]
        self.Twist, self.TwC = t["geometry_msgs/msg/Twist"], t["geometry_msgs/msg/TwistWithCovariance"]
        self.Odom, self.Range = t["nav_msgs/msg/Odometry"], t["sensor_msgs/msg/Range"]
        self.TF, self.TfS = t["tf2_msgs/msg/TFMessage"], t["geometry_msgs/msg/TransformStamped"]
        self.Transform = t["geometry_msgs/msg/Transform"]
        self.Marker, self.MarkerArray = t["visualization_msgs/msg/Marker"], t["visualization_msgs/msg/MarkerArray"]
        self.Color, self.Duration = t["std_msgs/msg/ColorRGBA"], t["builtin_interfaces/msg/Duration"]
        self.PoseStamped = t["geometry_msgs/msg/PoseStamped"]

    def header(self, ns: int, frame: str) -> Any:
        return self.Header(stamp=self.Time(sec=int(ns // 1_000_000_000), nanosec=int(ns % 1_000_000_000)),
                           frame_id=frame)

    def yaw_quat(self, yaw: float) -> Any:
        return self.Quat(x=0.0, y=0.0, z=math.sin(yaw / 2), w=math.cos(yaw / 2))

    def pose(self, x: float, y: float, yaw: float) -> Any:
        return self.Pose(position=self.Point(x=float(x), y=float(y), z=0.0), orientation=self.yaw_quat(float(yaw)))


def _pose_covariance(P: np.ndarray | None, i: int) -> np.ndarray:
    """Row-major 6x6 covariance of (x, y, z, roll, pitch, yaw) from the estimate's x, y, yaw block."""
    cov = np.zeros((6, 6))
    if P is None:
        return cov.reshape(-1)
    idx = (X, Y, YAW)
    out = (0, 1, 5)
    if P.ndim == 3:
        for a, ia in zip(out, idx):
            for b, ib in zip(out, idx):
                cov[a, b] = P[i, ia, ib]
    else:
        for a, ia in zip(out, idx):
            cov[a, a] = P[i, ia]
    return cov.reshape(-1)


def estimate_messages(log: SensorLog, est: Estimate, config: EstimatorConfig, ts: Any) -> list[tuple[str, str, int, Any]]:
    """``(topic, msgtype, stamp_ns, message)`` of the estimate, its ToF readings, the walls and ground truth."""
    m = _Msgs(ts)
    stamps = np.round(np.asarray(est.t_s, dtype=float) * 1e9).astype(np.int64)
    out: list[tuple[str, str, int, Any]] = []
    t0 = int(stamps[0])
    # The walls, once at the start (a marker with no lifetime stays).
    walls = Arena.from_config(config.arena).walls
    points = [m.Point(x=float(w[k]), y=float(w[k + 1]), z=0.0) for w in walls for k in (0, 2)]
    marker = m.Marker(header=m.header(t0, WORLD_FRAME), ns="arena", id=0, type=m.Marker.LINE_LIST,
                      action=m.Marker.ADD, pose=m.pose(0.0, 0.0, 0.0), scale=m.V3(x=0.02, y=0.0, z=0.0),
                      color=m.Color(r=0.9, g=0.9, b=0.9, a=1.0), lifetime=m.Duration(sec=0, nanosec=0),
                      frame_locked=False, points=points, colors=[], texture_resource="",
                      texture=ts.types["sensor_msgs/msg/CompressedImage"](header=m.header(0, ""), format="",
                                                                          data=np.zeros(0, np.uint8)),
                      uv_coordinates=[], text="", mesh_resource="",
                      mesh_file=ts.types["visualization_msgs/msg/MeshFile"](filename="", data=np.zeros(0, np.uint8)),
                      mesh_use_embedded_materials=False)
    out.append((WALLS_TOPIC, "visualization_msgs/msg/MarkerArray", t0, m.MarkerArray(markers=[marker])))
    statics = []
    for spec in config.tof.sensors:
        statics.append(m.TfS(header=m.header(t0, BODY_FRAME), child_frame_id=spec.stream, transform=m.Transform(
            translation=m.V3(x=float(spec.lever_x_m), y=float(spec.lever_y_m), z=0.0),
            rotation=m.yaw_quat(math.radians(spec.angle_deg)))))
    out.append(("/tf_static", "tf2_msgs/msg/TFMessage", t0, m.TF(transforms=statics)))
    Xs = est.X
    zero36 = np.zeros(36)
    for i, ns in enumerate(stamps):
        x, y, yaw = float(Xs[i, X]), float(Xs[i, Y]), float(Xs[i, YAW])
        pose = m.pose(x, y, yaw)
        cov = _pose_covariance(est.P, i)
        out.append((POSE_TOPIC, "geometry_msgs/msg/PoseWithCovarianceStamped", int(ns),
                    m.PwCS(header=m.header(ns, WORLD_FRAME), pose=m.PwC(pose=pose, covariance=cov))))
        c, s = math.cos(yaw), math.sin(yaw)
        vx, vy = float(Xs[i, VX]), float(Xs[i, VY])
        twist = m.Twist(linear=m.V3(x=c * vx + s * vy, y=-s * vx + c * vy, z=0.0),
                        angular=m.V3(x=0.0, y=0.0, z=float(Xs[i, YAW_RATE])))
        out.append((ODOM_TOPIC, "nav_msgs/msg/Odometry", int(ns), m.Odom(
            header=m.header(ns, WORLD_FRAME), child_frame_id=BODY_FRAME, pose=m.PwC(pose=pose, covariance=cov),
            twist=m.TwC(twist=twist, covariance=zero36))))
        out.append(("/tf", "tf2_msgs/msg/TFMessage", int(ns), m.TF(transforms=[m.TfS(
            header=m.header(ns, WORLD_FRAME), child_frame_id=BODY_FRAME,
            transform=m.Transform(translation=m.V3(x=x, y=y, z=0.0), rotation=m.yaw_quat(yaw)))])))
    d = est.diagnostics
    tof = np.flatnonzero(d["kind"] == TOF)
    sensors = config.tof.sensors
    # A reading's time is on the filter's clock; on the row clock it is where the rows put it.
    tof_t = np.asarray(d["t_s"], dtype=float)[tof]
    if est.clock_s is not None:
        tof_t = np.interp(tof_t, est.clock_s, est.t_s)
    for j, t_row in zip(tof, tof_t):
        spec = sensors[int(d["sensor"][j])]
        sensor, limits = spec.stream, config.tof.limits(spec)
        ns = int(round(float(t_row) * 1e9))
        accepted = int(d["reason"][j]) == ACCEPTED
        z = float(d["z"][j])
        out.append((tof_topic(sensor, accepted), "sensor_msgs/msg/Range", ns, m.Range(
            header=m.header(ns, sensor), radiation_type=m.Range.INFRARED, field_of_view=0.47,
            min_range=float(limits.min_range_m), max_range=float(limits.max_range_m), range=z)))
    gt = log.ground_truth
    if gt is not None:
        ok = gt.valid_position() & gt.valid_quaternion()
        yaw = gt.yaw_rad()
        for i in np.flatnonzero(ok):
            p, q = gt.position_m[i], gt.quaternion_wxyz[i]
            out.append((GT_TOPIC, "geometry_msgs/msg/PoseStamped", int(stamps[i]), m.PoseStamped(
                header=m.header(stamps[i], WORLD_FRAME), pose=m.pose(float(p[0]), float(p[1]), float(yaw[i])))))
            out.append((GT_RAW_TOPIC, "geometry_msgs/msg/PoseStamped", int(stamps[i]), m.PoseStamped(
                header=m.header(stamps[i], WORLD_FRAME),
                pose=m.Pose(position=m.Point(x=float(p[0]), y=float(p[1]), z=float(p[2])),
                            orientation=m.Quat(w=float(q[0]), x=float(q[1]), y=float(q[2]), z=float(q[3]))))))
    out.sort(key=lambda r: r[2])
    return out


def write_estimate_bag(log: SensorLog, est: Estimate, config: EstimatorConfig, path: str | Path,
                       storage: str = "mcap-file") -> Path:
    """Write the estimate's messages (module docstring) as one MCAP file (``mcap-file``) or a ROS 2 bag directory
    (``sqlite3`` or ``mcap`` storage). An existing file or bag at ``path`` is replaced."""
    ts = typestore()
    return write_messages(path, estimate_messages(log, est, config, ts), ts, storage)
