"""Metrics against hand-computed values, exports read back independently, the HTML report."""

from __future__ import annotations

import math

import numpy as np
import pytest

from arenaloc.estimator.batch import Estimate
from arenaloc.evaluation.metrics import (
    CHI2_95_3DOF,
    accuracy,
    evaluate,
    nees,
    rpe_se2,
    sensor_stats,
    wrap_deg,
)
from arenaloc.io.estimates import read_estimate_mat, write_estimate_mat, write_tum
from arenaloc.log import GroundTruth

from .conftest import needs_data


def _truth(xy, yaw_deg):
    n = len(yaw_deg)
    half = np.radians(np.asarray(yaw_deg, dtype=float)) / 2
    quat = np.column_stack([np.cos(half), np.zeros(n), np.zeros(n), np.sin(half)])
    return GroundTruth(np.arange(n) * 0.005, np.column_stack([np.asarray(xy, float), np.zeros(n)]), quat)


def _state(xy, yaw_deg):
    X = np.zeros((len(yaw_deg), 8))
    X[:, 0], X[:, 3] = np.asarray(xy, float).T
    X[:, 6] = np.radians(yaw_deg)
    return X


def test_wrap_deg():
    np.testing.assert_allclose(wrap_deg([179.0, 181.0, -181.0, 540.0, -180.0]), [179.0, -179.0, 179.0, 180.0, 180.0])


def test_accuracy_hand_computed_with_wrapping_and_excluded_rows():
    truth = _truth([[0, 0], [1, 1], [2, 2], [3, 3]], [179.0, -179.0, 0.0, 90.0])
    q = truth.quaternion_wxyz.copy()
    q[3] = 0.0  # an all-zero quaternion row, as in the real logs
    pos = truth.position_m.copy()
    pos[2] = np.nan  # no position in row 2
    truth = GroundTruth(truth.t_s, pos, q)
    X = _state([[0.03, 0.04], [1, 1], [2, 2], [3, 3.1]], [-179.0, 179.0, 3.0, 0.0])
    a = accuracy(X, truth)
    # Position errors 0.05, 0, (excluded), 0.1 -> RMSE sqrt((0.0025 + 0 + 0.01) / 3).
    assert a.position_rmse_m == pytest.approx(math.sqrt(0.0125 / 3))
    assert a.position_samples == 3 and a.excluded_position_rows == 1
    # Yaw errors +2 (wrapped, not 358), -2, 3, (row 3 excluded) -> sqrt((4 + 4 + 9) / 3).
    assert a.yaw_rmse_deg == pytest.approx(math.sqrt(17 / 3))
    assert a.yaw_samples == 3 and a.excluded_yaw_rows == 1
    assert a.max_position_error_m == pytest.approx(0.1)
    assert a.final_position_error_m == pytest.approx(0.1)


def test_nees_of_a_known_gaussian():
    rng = np.random.default_rng(1)
    n = 20000
    cov = np.array([[4e-4, 1e-4, 0.0], [1e-4, 2e-4, 0.0], [0.0, 0.0, 1e-4]])
    e = rng.multivariate_normal(np.zeros(3), cov, size=n)
    truth = _truth(np.zeros((n, 2)), np.zeros(n))
    X = np.zeros((n, 8))
    X[:, 0], X[:, 3], X[:, 6] = e[:, 0], e[:, 1], e[:, 2]
    P = np.zeros((n, 8, 8))
    P[:, np.ix_([0, 3, 6], [0, 3, 6])[0], np.ix_([0, 3, 6], [0, 3, 6])[1]] = cov
    for k in (1, 2, 4, 5, 7):
        P[:, k, k] = 1.0
    v = nees(X, P, truth)
    assert v.mean() == pytest.approx(3.0, rel=0.05)
    assert np.mean(v <= CHI2_95_3DOF) == pytest.approx(0.95, abs=0.01)
    # A covariance half as large doubles the NEES.
    assert nees(X, P / 2, truth).mean() == pytest.approx(2 * v.mean())


def test_rpe_se2_hand_computed():
    # Truth moves 1 m along x per row; the estimate moves 1.1 m along its own heading of 90 deg.
    truth = _truth([[0, 0], [1, 0]], [0.0, 0.0])
    X = _state([[0, 0], [0, 1.1]], [90.0, 90.0])
    t, r, pairs = rpe_se2(X, truth, truth.t_s, delta_s=0.005)
    # Both relative motions are "1.x m straight ahead, no turn": they differ by 0.1 m.
    assert pairs == 1 and t == pytest.approx(0.1) and r == pytest.approx(0.0)


def test_sensor_stats_counts_and_nis():
    d = {"kind": np.array([3, 3, 3, 0]), "sensor": np.array([0, 0, 1, 0]), "reason": np.array([0, 8, 0, 0]),
         "z": np.array([1.0, 2.0, 1.0, 0.1]), "h": np.array([0.9, 1.0, 1.0, 0.0]), "S": np.array([0.01, 0.01, 1.0, 0.01]),
         "t_s": np.zeros(4)}
    stats = {s.sensor: s for s in sensor_stats(d)}
    assert stats["tof1"].readings == 2 and stats["tof1"].accepted == 1
    assert stats["tof1"].rejected == {"chi2 gate": 1}
    assert stats["tof1"].nis_mean == pytest.approx(1.0)
    assert stats["tof2"].nis_mean == pytest.approx(0.0)
    assert stats["gyro"].nis_mean == pytest.approx(1.0)


def _estimate(n=50):
    t = np.arange(n) * 0.005
    X = np.zeros((n, 8))
    X[:, 0], X[:, 3], X[:, 6] = np.linspace(0, 1, n), np.linspace(0, -0.5, n), np.linspace(-3.0, 3.0, n)
    P = np.tile(np.eye(8) * 1e-4, (n, 1, 1))
    diag = {k: np.zeros(3) for k in ("t_s", "z", "h", "S")} | {k: np.zeros(3, dtype=np.int64) for k in ("kind", "sensor", "reason")}
    return Estimate("demo", t, X, P, diag, 0.01, np.zeros(3), 0.02, np.zeros(n), "gt", t + 0.001)


def test_tum_read_back_by_an_independent_parser(tmp_path):
    est = _estimate()
    path = write_tum(est, tmp_path / "demo.tum")
    rows = []
    for line in path.read_text().splitlines():  # TUM: timestamp tx ty tz qx qy qz qw
        if line.strip() and not line.startswith("#"):
            rows.append([float(v) for v in line.split()])
    rows = np.array(rows)
    assert rows.shape == (50, 8)
    np.testing.assert_allclose(rows[:, 0], est.t_s, atol=1e-9)
    np.testing.assert_allclose(rows[:, 1:3], est.X[:, [0, 3]], atol=1e-9)
    yaw = 2 * np.arctan2(rows[:, 6], rows[:, 7])
    np.testing.assert_allclose(np.angle(np.exp(1j * (yaw - est.X[:, 6]))), 0, atol=1e-8)


def test_estimate_mat_round_trip(tmp_path):
    est = _estimate()
    back = read_estimate_mat(write_estimate_mat(est, tmp_path / "demo_estimated.mat"))
    np.testing.assert_array_equal(back.X, est.X)
    np.testing.assert_array_equal(back.P, est.P)
    np.testing.assert_array_equal(back.clock_s, est.clock_s)
    assert back.init == "gt" and back.frame_yaw_offset_rad == pytest.approx(0.02)
    for k, v in est.diagnostics.items():
        np.testing.assert_array_equal(back.diagnostics[k], v)


@pytest.mark.parametrize("symmetric", [True, False])
def test_estimate_mat_is_the_file_scipy_writes(tmp_path, symmetric):
    """P_Est written in blocks (no whole-array copy) is byte for byte the variable
    scipy.io.savemat writes, for a symmetric covariance and for one that is not exactly so."""
    import dataclasses

    import scipy.io

    rng = np.random.default_rng(1)
    A = rng.normal(size=(50, 8, 8))
    P = A @ A.transpose(0, 2, 1)
    if not symmetric:
        P[7, 0, 1] += 1e-12
    est = dataclasses.replace(_estimate(), P=P)
    path = write_estimate_mat(est, tmp_path / "demo_estimated.mat")
    ours = path.read_bytes()
    # The same variables, all through scipy (P_Est last, as write_estimate_mat orders them).
    m = scipy.io.loadmat(path)
    np.testing.assert_array_equal(m["P_Est"], np.transpose(P, (1, 2, 0)))
    assert list(k for k in m if not k.startswith("__"))[-1] == "P_Est"
    data = {k: v for k, v in m.items() if not k.startswith("__")}
    scipy.io.savemat(tmp_path / "scipy.mat", data)
    theirs = (tmp_path / "scipy.mat").read_bytes()
    assert len(ours) == len(theirs)
    assert ours[116:] == theirs[116:]  # all but the header text, which holds the time of writing


@needs_data
def test_evaluation_of_a_real_run(real_logs):
    from arenaloc.config import default_config
    from arenaloc.estimator.batch import localize

    log = real_logs["task2_1"]
    est = localize(log, default_config())
    ev = evaluate(est.X, est.P, log.ground_truth, log.t_s, est.diagnostics)
    assert ev.accuracy.position_rmse_m < 0.035
    assert set(ev.segment_rmse_m) == {"still", "straight", "turn"}
    assert ev.segment_rows["turn"] > 0 and ev.segment_rows["straight"] > 0
    assert 1.0 < ev.nees_mean < 10.0
    tof = [s for s in ev.sensors if s.sensor.startswith("tof")]
    assert len(tof) == 3 and all(0.5 < s.nis_mean < 2.0 for s in tof)
    assert ev.glitch_rows > 0  # task2_1 has position jumps (data README)


@needs_data
def test_html_report_renders_in_headless_chromium(real_logs, tmp_path):
    """Every real task log's report page is written; one renders in Chromium to a non-blank PNG."""
    import shutil
    import subprocess

    from arenaloc.arena import Arena
    from arenaloc.config import default_config
    from arenaloc.estimator.batch import localize
    from arenaloc.evaluation.report import write_report

    config = default_config()
    items = []
    for name in ("task1_1", "task1_2", "task2_1", "task2_2", "task2_3"):
        log = real_logs[name]
        est = localize(log, config)
        items.append((log, est, evaluate(est.X, est.P, log.ground_truth, log.t_s, est.diagnostics)))
    index = write_report(items, tmp_path, Arena.from_config(config.arena).walls, 3)
    text = index.read_text()
    for name in ("task1_1", "task2_3"):
        assert f"{name}.html" in text
        page = (tmp_path / f"{name}.html").read_text()
        assert page.count("data:image/png;base64,") == 5 and "position RMSE" in page
    browser = shutil.which("chromium") or shutil.which("chromium-browser")
    if browser is None:
        pytest.skip("chromium not installed (.ci/run installs Debian's chromium)")
    shot = tmp_path / "shot.png"
    subprocess.run([browser, "--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
                    "--disable-background-networking", "--disable-component-update", "--disable-sync",
                    f"--user-data-dir={tmp_path / 'profile'}", "--window-size=1100,1400", f"--screenshot={shot}",
                    (tmp_path / "task2_1.html").as_uri()], capture_output=True, timeout=120, check=False)
    assert shot.is_file()
    import matplotlib.image

    img = matplotlib.image.imread(shot)
    assert img.shape[0] == 1400 and img.std() > 0.05  # a page with content, not a blank screen


def _screenshot(browser: str, page, shot, profile, height: int = 900) -> np.ndarray:
    import subprocess

    import matplotlib.image

    subprocess.run([browser, "--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
                    "--disable-background-networking", "--disable-component-update", "--disable-sync",
                    f"--user-data-dir={profile}", f"--window-size=1100,{height}", f"--screenshot={shot}",
                    page.as_uri()], capture_output=True, timeout=120, check=False)
    assert shot.is_file()
    return np.round(matplotlib.image.imread(shot)[..., :3] * 255).astype(int)


def _pixels_of(img: np.ndarray, hex_colour: str) -> int:
    rgb = [int(hex_colour[i:i + 2], 16) for i in (1, 3, 5)]
    return int(np.all(np.abs(img - rgb) <= 1, axis=-1).sum())


@needs_data
def test_inconsistent_run_is_flagged_visibly_in_chromium(real_logs, tmp_path):
    """calib1_rotate from ground truth's start (0.109 m, NEES 329 in the start frame) is flagged on the index and its
    page, which a headless browser shows (the flag's colours are on screen); task1_1's row and page
    are not flagged."""
    import re
    import shutil

    from arenaloc.arena import Arena
    from arenaloc.config import default_config
    from arenaloc.estimator.batch import localize
    from arenaloc.evaluation.report import write_report

    config = default_config()
    items = []
    for name in ("calib1_rotate", "task1_1"):
        log = real_logs[name]
        est = localize(log, config)
        items.append((log, est, evaluate(est.X, est.P, log.ground_truth, log.t_s, est.diagnostics)))
    index = write_report(items, tmp_path, Arena.from_config(config.arena).walls, 3)
    rows = dict(re.findall(r"<a href='(\w+)\.html'>.*?</td>(.*?)</tr>", index.read_text()))
    assert "inconsistent position: frame offset" in rows["calib1_rotate"]
    assert "inconsistent position" not in rows["task1_1"]
    page = (tmp_path / "calib1_rotate.html").read_text()
    assert "id='consistency-flags'" in page and "points at <b>frame offset</b>" in page
    assert "consistency-flags" not in (tmp_path / "task1_1.html").read_text()
    browser = shutil.which("chromium") or shutil.which("chromium-browser")
    if browser is None:
        pytest.skip("chromium not installed (.ci/run installs Debian's chromium)")
    shot = _screenshot(browser, index, tmp_path / "index.png", tmp_path / "profile", 400)
    assert _pixels_of(shot, "#fff0e8") > 200  # the flag badge's background
    assert _pixels_of(shot, "#fff6f0") > 500  # the flagged row's background
    shot = _screenshot(browser, tmp_path / "calib1_rotate.html", tmp_path / "page.png", tmp_path / "profile")
    assert _pixels_of(shot, "#fff4ee") > 5000  # the "Inconsistent run" box, in the first screen
    clean = _screenshot(browser, tmp_path / "task1_1.html", tmp_path / "clean.png", tmp_path / "profile")
    assert _pixels_of(clean, "#fff4ee") == 0


def test_trajectory_plot_colours_the_error_and_zooms_on_the_worst():
    """The path is coloured by position error (one value per segment), the right panel is zoomed
    on the stretch around the largest error, and the NIS plot draws no clipping floor."""
    from matplotlib.collections import LineCollection

    from arenaloc.arena import Arena
    from arenaloc.config import default_config
    from arenaloc.estimator.batch import localize
    from arenaloc.evaluation import plots
    from arenaloc.evaluation.metrics import position_error_m
    from arenaloc.simulation import simulate

    config = default_config()
    log = simulate("circuit", seed=0)
    est = localize(log, config)
    fig = plots.trajectory(log, est, Arena.from_config(config.arena).walls)
    ax, zoom = fig.axes[:2]
    (lc,) = [c for c in ax.collections if isinstance(c, LineCollection)]
    err = position_error_m(est.X, log.ground_truth)
    assert np.allclose(np.sort(lc.get_array()), np.sort(err[:-1][np.isfinite(err[:-1])]))
    k = int(np.nanargmax(err))
    x0, x1 = zoom.get_xlim()
    y0, y1 = zoom.get_ylim()
    assert x0 < est.X[k, 0] < x1 and y0 < est.X[k, 3] < y1 and (x1 - x0) < 0.5 * 2.44
    assert len(fig.axes) == 3  # and the colour bar
    fig = plots.innovations(log, est, 3)
    ys = np.concatenate([ln.get_ydata() for ln in fig.axes[1].lines if ln.get_marker() == "."])
    assert ys.size > 1000 and ys.min() > 0
    assert np.mean(ys == ys.min()) < 0.01  # no pile of points on a floor value


def test_segment_labels_with_repeated_times():
    """A repeated timestamp (CSV or MAT logs may have them) leaves its row unlabelled, no division by zero."""
    import warnings

    from arenaloc.evaluation.metrics import segment_labels
    from arenaloc.simulation import simulate

    sim = simulate("circuit", seed=0)
    gt = sim.ground_truth
    t = sim.t_s.copy()
    t[1001] = t[1000]  # row 1001 repeats row 1000's time
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # a RuntimeWarning from np.gradient fails the test
        labels = segment_labels(gt, t)
    assert labels[1001] == -1
    assert np.array_equal(labels[:1000] >= 0, np.ones(1000, bool)) and (labels >= 0).mean() > 0.99


def test_nees_in_the_start_frame_leaves_out_a_constant_heading_offset():
    """A heading off by 5 deg from the start on (a blind start's error): the raw NEES blames it
    on the estimate, the start frame's NEES is the consistent 3 the covariance claims."""
    from arenaloc.evaluation.metrics import start_frame_offset_rad

    rng = np.random.default_rng(2)
    n = 4000
    cov = np.diag([1e-4, 1e-4, 1e-4])
    e = rng.multivariate_normal(np.zeros(3), cov, size=n)
    truth = _truth(np.zeros((n, 2)), np.zeros(n))
    X = _state(e[:, :2], np.degrees(e[:, 2]) + 5.0)
    P = np.tile(np.eye(8), (n, 1, 1))
    P[:, 0, 0] = P[:, 3, 3] = P[:, 6, 6] = 1e-4
    assert nees(X, P, truth).mean() > 50
    offset = start_frame_offset_rad(X, truth)
    assert math.degrees(offset) == pytest.approx(5.0, abs=0.2)
    assert nees(X, P, truth, offset).mean() == pytest.approx(3.0, rel=0.1)
    ev = evaluate(X, P, truth, truth.t_s)
    assert ev.nees_mean > 50 and ev.nees_start_frame_mean == pytest.approx(3.0, rel=0.1)


@needs_data
def test_no_blind_run_on_the_task_logs_is_flagged_for_position(real_logs):
    """Blind starts were all flagged (NEES 237-3,590, blamed on ground truth): the frame a blind run
    starts in differs from the motion capture's by the start heading's error and the rigid body's
    mount on the robot, outside the run's covariance by design, and is now left out. The raw NEES
    still says so on most of these logs."""
    from arenaloc.config import default_config
    from arenaloc.estimator.batch import localize
    from arenaloc.evaluation.consistency import position_flag

    config = default_config()
    raw = []
    for name in ("task1_1", "task1_2", "task2_1", "task2_2", "task2_3"):
        log = real_logs[name]
        est = localize(log, config, "blind")
        ev = evaluate(est.X, est.P, log.ground_truth, log.t_s, est.diagnostics)
        assert position_flag(ev) is None, (name, ev.nees_mean, ev.nees_start_frame_mean)
        raw.append(ev.nees_mean)
    assert sum(n > 16.27 for n in raw) >= 3, raw  # the frame offset is there to be left out


@pytest.mark.parametrize("turn_deg, spin_in_place", [(180.0, False), (90.0, False), (180.0, True)])
def test_a_path_that_is_the_truth_turned_is_named_arena_symmetry(turn_deg, spin_in_place):
    """A global start in a square arena can lock onto the path's image turned by 90 or 180 deg:
    the flag names the symmetry, not ground truth or a frame offset; a robot spinning in place
    (a path of a few cm) shows no turn and is not called symmetric."""
    from arenaloc.evaluation.consistency import Cause, position_flag

    n = 3000
    t = np.linspace(0, 2 * np.pi, n)
    radius = 0.02 if spin_in_place else 0.8
    xy = np.column_stack([radius * np.cos(t) + 0.1 * np.sin(3 * t), radius * np.sin(t) - 0.3])
    truth = _truth(xy, np.degrees(t))
    a = math.radians(turn_deg)
    turned = xy @ np.array([[math.cos(a), math.sin(a)], [-math.sin(a), math.cos(a)]])
    X = _state(turned + 0.003 * np.random.default_rng(0).standard_normal((n, 2)), np.degrees(t) + turn_deg)
    P = np.tile(np.eye(8) * 1e-4, (n, 1, 1))
    flag = position_flag(evaluate(X, P, truth, truth.t_s))
    assert flag is not None
    if spin_in_place:
        assert flag.cause is not Cause.SYMMETRY
    else:
        assert flag.cause is Cause.SYMMETRY and f"turned by {turn_deg:+.0f} deg" in flag.evidence.replace("-180", "+180")
