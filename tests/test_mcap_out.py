"""run --mcap / --rosbag: ROS 2 messages that the mcap reader decodes; ground truth as TUM beside the estimate."""

from __future__ import annotations

import json
import subprocess
import sys
from collections import Counter
from importlib import resources

import numpy as np
import pytest

pytest.importorskip("mcap_ros2")

from arenaloc.io import load_log  # noqa: E402
from arenaloc.io.csv import write_csv_log  # noqa: E402
from arenaloc.simulation import simulate  # noqa: E402

from .conftest import arenaloc  # noqa: E402


@pytest.fixture(scope="module")
def run_outputs(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("mcap")
    log = simulate("circuit", seed=4)
    path = write_csv_log(log, tmp / "circ.csv")
    out = tmp / "out"
    arenaloc("run", str(path), "-o", str(out), "--mcap", str(tmp / "circ.mcap"), "--rosbag", str(tmp / "circ_bag"))
    return tmp, out, log


def _decoded(path):
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory

    with open(path, "rb") as fh:
        reader = make_reader(fh, decoder_factories=[DecoderFactory()])
        return [(schema.name, schema.encoding, channel.topic, channel.message_encoding, msg)
                for schema, channel, _, msg in reader.iter_decoded_messages()]


def test_mcap_is_read_back_with_ros2_schemas(run_outputs):
    tmp, out, log = run_outputs
    rows = _decoded(tmp / "circ.mcap")
    assert {(r[1], r[3]) for r in rows} == {("ros2msg", "cdr")}
    kinds = Counter((r[2], r[0]) for r in rows)
    assert kinds[("/arenaloc/pose", "geometry_msgs/msg/PoseWithCovarianceStamped")] == log.n_samples
    assert kinds[("/arenaloc/odom", "nav_msgs/msg/Odometry")] == log.n_samples
    assert kinds[("/arenaloc/walls", "visualization_msgs/msg/MarkerArray")] == 1
    assert kinds[("/ground_truth", "geometry_msgs/msg/PoseStamped")] == log.n_samples
    for tof in ("tof1", "tof2", "tof3"):
        assert kinds[(f"/arenaloc/tof/{tof}/accepted", "sensor_msgs/msg/Range")] > 300
    n_tof = sum(v for (topic, _), v in kinds.items() if topic.startswith("/arenaloc/tof/"))
    assert n_tof == sum(log.streams[t].n_readings for t in ("tof1", "tof2", "tof3"))
    # The pose messages are the estimate written beside them.
    est = np.loadtxt(out / "circ_estimated.csv", delimiter=",", skiprows=1)
    poses = [r[4] for r in rows if r[2] == "/arenaloc/pose"]
    x = np.array([p.pose.pose.position.x for p in poses])
    y = np.array([p.pose.pose.position.y for p in poses])
    yaw = np.array([2 * np.arctan2(p.pose.pose.orientation.z, p.pose.pose.orientation.w) for p in poses])
    np.testing.assert_allclose(x, est[:, 1], atol=1e-8)
    np.testing.assert_allclose(y, est[:, 4], atol=1e-8)
    np.testing.assert_allclose(np.angle(np.exp(1j * (yaw - est[:, 7]))), 0, atol=1e-7)
    cov = np.array(poses[-1].pose.covariance).reshape(6, 6)
    assert cov[0, 0] > 0 and cov[5, 5] > 0 and np.allclose(cov, cov.T)
    walls = [r[4] for r in rows if r[2] == "/arenaloc/walls"][0]
    assert len(walls.markers[0].points) == 8  # the square's 4 walls


def test_rosbag_dir_reads_back(run_outputs):
    from rosbags.highlevel import AnyReader

    tmp, _, log = run_outputs
    with AnyReader([tmp / "circ_bag"]) as reader:
        topics = {c.topic: c.msgcount for c in reader.connections}
    assert topics["/arenaloc/pose"] == log.n_samples and "/tf" in topics and "/tf_static" in topics


def test_ground_truth_tum_beside_the_estimate(run_outputs):
    _, out, log = run_outputs
    gt = np.loadtxt(out / "circ_groundtruth.tum")
    est = np.loadtxt(out / "circ_estimated.tum")
    assert gt.shape == est.shape == (log.n_samples, 8)
    np.testing.assert_array_equal(gt[:, 0], est[:, 0])  # the same stamps: evo associates every row
    np.testing.assert_allclose(gt[:, 1:3], log.ground_truth.position_m[:, :2], atol=1e-9)
    assert np.all(gt[:, 3] == 0)
    # What evo_ape would compute without alignment equals the run's position RMSE.
    rmse = float(np.sqrt(np.mean(np.sum((gt[:, 1:3] - est[:, 1:3]) ** 2, axis=1))))
    from arenaloc.evaluation.metrics import accuracy

    back = load_log(out.parent / "circ.csv")
    est_x = np.loadtxt(out / "circ_estimated.csv", delimiter=",", skiprows=1)[:, 1:9]
    assert abs(rmse - accuracy(est_x, back.ground_truth).position_rmse_m) < 1e-6


def test_a_range_message_is_the_reading_corrected_by_its_sensors_bias_and_scale(run_outputs):
    """Each ``/arenaloc/tof/<sensor>/...`` ``Range`` carries the reading with its sensor's bias and
    scale applied (the filter's z): the length `live --foxglove` draws the same sensor's beam."""
    from arenaloc.config import EstimatorConfig, default_config
    from arenaloc.estimator.batch import localize
    from arenaloc.io.mcap_out import estimate_messages, tof_topic
    from arenaloc.io.rosbag import typestore

    _, _, log = run_outputs
    data = default_config().model_dump()
    data["tof"]["sensors"][1].update(range_bias_m=0.02, range_scale=1.05)
    config = EstimatorConfig.model_validate(data)
    messages = estimate_messages(log, localize(log, config, "gt"), config, typestore())
    ranges = [m.range for topic, _, _, m in messages if topic in {tof_topic("tof2", True), tof_topic("tof2", False)}]
    _, raw = log.streams["tof2"].readings()
    assert len(ranges) == len(raw) > 300
    np.testing.assert_allclose(np.sort(ranges), np.sort((raw[:, 0] - 0.02) / 1.05), rtol=0, atol=1e-12)


def test_foxglove_layout_names_the_topics_written():
    layout = json.loads(resources.files("arenaloc").joinpath("foxglove_layout.json").read_text())
    topics = layout["configById"]["3D!arenaloc"]["topics"]
    assert {"/arenaloc/walls", "/arenaloc/pose", "/ground_truth", "/arenaloc/tof/tof1/accepted"} <= set(topics)


def test_one_clock_and_one_plane_in_every_output(tmp_path):
    """task2_1 runs on its rebuilt sample clock, 1.19 s from the row clock by its end: the MCAP's
    stamps are the TUM/CSV row times all the same, and its ground truth is the TUM file's (z = 0,
    yaw only), the measured pose kept beside it."""
    from .conftest import log_path, needs_data  # noqa: F401 - the data may be missing

    path = log_path("task2_1")
    if not path.exists():
        pytest.skip("real logs not available")
    out = tmp_path / "out"
    proc = subprocess.run([sys.executable, "-m", "arenaloc", "run", str(path), "-o", str(out), "--mcap",
                           str(tmp_path / "t.mcap")], capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr
    rows = _decoded(tmp_path / "t.mcap")
    tum = np.loadtxt(out / "task2_1_estimated.tum")
    stamps = np.array([r[4].header.stamp.sec + r[4].header.stamp.nanosec * 1e-9 for r in rows if r[2] == "/arenaloc/pose"])
    assert abs(stamps[0] - tum[0, 0]) < 1e-3 and abs(stamps[-1] - tum[-1, 0]) < 1e-3  # were 1.19 s apart at the end
    gt_tum = np.loadtxt(out / "task2_1_groundtruth.tum")
    gt = [r[4] for r in rows if r[2] == "/ground_truth"]
    assert len(gt) == len(gt_tum)
    np.testing.assert_allclose([[g.pose.position.x, g.pose.position.y, g.pose.position.z, g.pose.orientation.x,
                                 g.pose.orientation.y] for g in gt], np.column_stack([gt_tum[:, 1:3], np.zeros((len(gt), 3))]),
                               atol=1e-9)
    raw = [r[4] for r in rows if r[2] == "/ground_truth/raw"]
    assert len(raw) == len(gt) and max(abs(g.pose.position.z) for g in raw) > 0.01  # the marker height, kept
    tof_t = np.array([r[4].header.stamp.sec + r[4].header.stamp.nanosec * 1e-9 for r in rows
                      if r[2].startswith("/arenaloc/tof/")])
    assert tof_t.min() >= tum[0, 0] - 1e-3 and tof_t.max() <= tum[-1, 0] + 1e-3
