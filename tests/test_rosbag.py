"""ROS bags and MCAP in: the same estimates as the original log; odd bags warn; a corrupt bag is one line."""

from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("rosbags")

from arenaloc.config import default_config, load_config  # noqa: E402
from arenaloc.errors import InputError  # noqa: E402
from arenaloc.estimator.batch import best_start, run_estimator  # noqa: E402
from arenaloc.io import load_log  # noqa: E402
from arenaloc.io.rosbag import _messages, ros_representable, typestore, write_bag  # noqa: E402
from arenaloc.simulation import simulate  # noqa: E402
from arenaloc.validation import check_log  # noqa: E402

from .conftest import ALL_LOGS, log_path, needs_data  # noqa: E402


def _same_estimates(original, back, config):
    """The reader hands the filter the same readings at the same times, and the start search the
    same window (it reads it on the filter's clock: a bag has only the stamps' physical time), so
    the whole run, the bag's own start search included, is the original's."""
    ref = ros_representable(original, config)
    start = best_start(ref, config, "gt")
    assert best_start(back, config, "gt") == start
    a = run_estimator(ref, config, **start.run_kwargs(), covariance="diag")
    b = run_estimator(back, config, **best_start(back, config, "gt").run_kwargs(), covariance="diag")
    assert a.X.shape == b.X.shape
    np.testing.assert_allclose(b.X, a.X, rtol=0, atol=1e-9)
    np.testing.assert_allclose(b.P, a.P, rtol=0, atol=1e-9)


@pytest.mark.parametrize("storage, suffix", [("sqlite3", ""), ("mcap-file", ".mcap")])
@pytest.mark.parametrize("source", ["sim"] + [pytest.param(n, marks=needs_data) for n in ALL_LOGS])
def test_bag_and_mcap_give_the_same_estimates(tmp_path, source, storage, suffix):
    config = default_config()
    log = simulate("circuit", seed=2) if source == "sim" else load_log(log_path(source))
    path = write_bag(log, tmp_path / f"{source}{suffix}", config, storage=storage)
    back = load_log(path, config)
    assert "bag" not in back.meta, back.meta.get("bag")
    for name in ("gyro", "accel", "tof1", "tof2", "tof3"):
        assert back.streams[name].n_readings == log.streams[name].n_readings
    _same_estimates(log, back, config)


def _write(path, messages, ts):
    from rosbags.rosbag2 import Writer

    with Writer(path, version=9) as writer:
        cons = {}
        for topic, msgtype, ns, msg in messages:
            if topic not in cons:
                cons[topic] = writer.add_connection(topic, msgtype, typestore=ts)
            writer.write(cons[topic], ns, ts.serialize_cdr(msg, msgtype))
    return path


def test_odd_bags_warn_and_still_run(tmp_path):
    config = default_config()
    ts = typestore()
    log = simulate("still", seed=0, duration_s=6.0)
    messages = [m for m in _messages(log, config, ts) if m[0] not in ("/tof2", "/mag")]
    String = ts.types["std_msgs/msg/String"]
    messages += [("/chatter", "std_msgs/msg/String", 10, String(data="hi")),
                 ("/mag", "std_msgs/msg/String", 20, String(data="not a field"))]
    # Out of stamp order: two ToF messages received in swapped order (their header stamps untouched).
    tof1 = [i for i, m in enumerate(messages) if m[0] == "/tof1"]
    (t3, m3), (t4, m4) = ((messages[i][2], messages[i][3]) for i in tof1[3:5])
    messages[tof1[3]], messages[tof1[4]] = ("/tof1", messages[tof1[3]][1], t3, m4), ("/tof1", messages[tof1[4]][1], t4, m3)
    back = load_log(_write(tmp_path / "odd", messages, ts), config)
    warnings = " | ".join(check_log(back))
    assert "topic(s) not used: /chatter (std_msgs/msg/String)" in warnings
    assert "no topic /tof2: tof2 absent" in warnings
    assert "topic /mag is std_msgs/msg/String, not sensor_msgs/msg/MagneticField: mag not read" in warnings
    assert "1 tof1 message(s) out of stamp order (sorted)" in warnings
    assert np.all(np.diff(back.streams["tof1"].readings()[0]) > 0)
    assert back.streams["tof1"].n_readings == log.streams["tof1"].n_readings
    from arenaloc.estimator.batch import localize

    est = localize(back, config, "gt", covariance="none")
    assert np.all(np.isfinite(est.X))


def test_topics_mapping_laserscan_beam_and_odometry(tmp_path):
    config = default_config()
    ts = typestore()
    log = simulate("still", seed=1, duration_s=6.0)
    Scan, Odom = ts.types["sensor_msgs/msg/LaserScan"], ts.types["nav_msgs/msg/Odometry"]
    PwC, TwC = ts.types["geometry_msgs/msg/PoseWithCovariance"], ts.types["geometry_msgs/msg/TwistWithCovariance"]
    Tw, V3 = ts.types["geometry_msgs/msg/Twist"], ts.types["geometry_msgs/msg/Vector3"]
    out = []
    for topic, msgtype, ns, msg in _messages(log, config, ts):
        if topic == "/tof1":
            out.append(("/scan", "sensor_msgs/msg/LaserScan", ns, Scan(
                header=msg.header, angle_min=0.0, angle_max=0.1, angle_increment=0.1, time_increment=0.0,
                scan_time=0.0, range_min=0.0, range_max=4.0, ranges=np.array([9.0, msg.range], dtype=np.float32),
                intensities=np.zeros(0, dtype=np.float32))))
        elif topic == "/ground_truth":
            zero = V3(x=0.0, y=0.0, z=0.0)
            out.append(("/mocap/odom", "nav_msgs/msg/Odometry", ns, Odom(
                header=msg.header, child_frame_id="base_link", pose=PwC(pose=msg.pose, covariance=np.zeros(36)),
                twist=TwC(twist=Tw(linear=zero, angular=zero), covariance=np.zeros(36)))))
        else:
            out.append((topic, msgtype, ns, msg))
    path = _write(tmp_path / "mapped", out, ts)
    cfg_path = tmp_path / "topics.toml"
    cfg_path.write_text('[input.topics]\ntof1 = "/scan[1]"\nground_truth = "/mocap/odom"\n')
    mapped = load_config(cfg_path)
    back = load_log(path, mapped)
    assert "bag" not in back.meta, back.meta.get("bag")
    np.testing.assert_array_equal(back.streams["tof1"].readings()[1][:, 0],
                                  log.streams["tof1"].readings()[1][:, 0].astype(np.float32))
    np.testing.assert_array_equal(back.ground_truth.position_m, log.ground_truth.position_m)


@pytest.mark.parametrize("damage", ["truncated_mcap", "garbage_db3", "garbage_bag"])
def test_corrupt_bag_is_one_line(tmp_path, damage):
    config = default_config()
    log = simulate("still", seed=0, duration_s=5.0)
    if damage == "truncated_mcap":
        good = write_bag(log, tmp_path / "good.mcap", config, storage="mcap-file").read_bytes()
        path = tmp_path / "bad.mcap"
        path.write_bytes(good[: len(good) // 2])
    elif damage == "garbage_db3":
        path = write_bag(log, tmp_path / "bag", config)
        db = next(path.glob("*.db3"))
        db.write_bytes(b"not sqlite" * 100)
    else:
        path = tmp_path / "bad.bag"
        path.write_bytes(b"#ROSBAG V2.0\n" + bytes(range(256)) * 4)
    with pytest.raises(InputError) as err:
        load_log(path, config)
    msg = str(err.value)
    assert msg.startswith(str(path)) and "\n" not in msg and "not a readable bag" in msg


def test_ros1_bag_gives_the_same_estimates(tmp_path):
    """A ROS 1 bag (the ROS 2 bag converted by rosbags, types mapped to ROS 1 Noetic's)."""
    from rosbags.convert import convert
    from rosbags.typesys import Stores, get_typestore

    config = default_config()
    log = simulate("circuit", seed=5)
    ros2 = write_bag(log, tmp_path / "ros2", config)
    ros1 = tmp_path / "run.bag"
    convert([ros2], ros1, dst_storage="", dst_version=2, compress=None, compress_mode="file",
            default_typestore=typestore(), typestore=get_typestore(Stores.ROS1_NOETIC), exclude_topics=[],
            include_topics=[], exclude_msgtypes=[], include_msgtypes=[])
    back = load_log(ros1, config)
    assert "bag" not in back.meta, back.meta.get("bag")
    _same_estimates(log, back, config)


def test_ground_truth_from_tf(tmp_path):
    config = default_config()
    ts = typestore()
    log = simulate("still", seed=2, duration_s=5.0)
    TF, TfS, Tr = (ts.types[n] for n in ("tf2_msgs/msg/TFMessage", "geometry_msgs/msg/TransformStamped",
                                         "geometry_msgs/msg/Transform"))
    V3 = ts.types["geometry_msgs/msg/Vector3"]
    out = []
    for topic, msgtype, ns, msg in _messages(log, config, ts):
        if topic != "/ground_truth":
            out.append((topic, msgtype, ns, msg))
            continue
        p = msg.pose.position
        other = TfS(header=msg.header, child_frame_id="camera", transform=Tr(translation=V3(x=9.0, y=9.0, z=9.0),
                                                                             rotation=msg.pose.orientation))
        mocap = TfS(header=msg.header, child_frame_id="base_link",
                    transform=Tr(translation=V3(x=p.x, y=p.y, z=p.z), rotation=msg.pose.orientation))
        out.append(("/tf", "tf2_msgs/msg/TFMessage", ns, TF(transforms=[other, mocap])))
    cfg_path = tmp_path / "tf.toml"
    cfg_path.write_text('[input.topics]\nground_truth = "tf:world->base_link"\n')
    back = load_log(_write(tmp_path / "tf", out, ts), load_config(cfg_path))
    np.testing.assert_array_equal(back.ground_truth.position_m, log.ground_truth.position_m)
    np.testing.assert_array_equal(back.ground_truth.quaternion_wxyz, log.ground_truth.quaternion_wxyz)


def test_repeated_stamps_are_said_not_collapsed_silently(tmp_path):
    """Two messages on one stamp are one reading (the last): a bag whose IMU stamps repeat lost
    1,483 readings without a word; now it is a warning with the count."""
    config = default_config()
    ts = typestore()
    log = simulate("still", seed=0, duration_s=6.0)
    messages = list(_messages(log, config, ts))
    tof1 = [m for m in messages if m[0] == "/tof1"][:10]
    back = load_log(_write(tmp_path / "twice", sorted(messages + tof1, key=lambda m: m[2]), ts), config)
    warnings = " | ".join(check_log(back))
    assert "10 tof1 message(s) repeat the stamp of the one before" in warnings, warnings
    assert back.streams["tof1"].n_readings == log.streams["tof1"].n_readings


def test_inspect_lists_the_topics_of_a_bag_it_cannot_read_as_a_log(tmp_path):
    """A bag of topics the mapping does not name was exit 2 with a decoding error and no list:
    the list is what a user needs to write the mapping."""
    import json
    import os
    import subprocess
    import sys
    from pathlib import Path

    ts = typestore()
    String = ts.types["std_msgs/msg/String"]
    bag = _write(tmp_path / "chatter", [("/chatter", "std_msgs/msg/String", k * 100_000_000, String(data="hi"))
                                        for k in range(5)], ts)
    env = {**os.environ, "PYTHONPATH": str(Path(__file__).parents[1] / "src")}
    proc = subprocess.run([sys.executable, "-m", "arenaloc", "inspect", str(bag)], capture_output=True, text=True,
                          env=env)
    assert proc.returncode == 2 and "/chatter" in proc.stdout and "std_msgs/msg/String" in proc.stdout, proc
    assert proc.stderr.count("\n") == 1 and "input.topics.imu" in proc.stderr and "header" not in proc.stderr
    proc = subprocess.run([sys.executable, "-m", "arenaloc", "inspect", str(bag), "--json"], capture_output=True,
                          text=True, env=env)
    (entry,) = json.loads(proc.stdout)
    assert entry["topics"][0]["topic"] == "/chatter" and "input.topics.imu" in entry["error"]


def test_a_bag_that_cannot_be_written_is_an_output_error_and_nothing_is_left(tmp_path, monkeypatch):
    """sqlite's 'database or disk is full' (a full disk under --rosbag) was exit 70; it is an
    OutputError naming the bag, and neither the bag nor a half-written one is left."""
    import sqlite3

    from rosbags.rosbag2 import Writer

    from arenaloc.errors import OutputError
    from arenaloc.io.rosbag import write_messages

    def full(self, *args, **kwargs):  # noqa: ANN001, ANN002, ANN003, ANN202 - Writer.write's
        raise sqlite3.OperationalError("database or disk is full")

    monkeypatch.setattr(Writer, "write", full)
    ts = typestore()
    String = ts.types["std_msgs/msg/String"]
    with pytest.raises(OutputError, match="database or disk is full"):
        write_messages(tmp_path / "bag", [("/chatter", "std_msgs/msg/String", 1, String(data="hi"))], ts)
    assert list(tmp_path.iterdir()) == []
