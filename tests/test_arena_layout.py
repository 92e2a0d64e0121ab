"""Any robot: polygon arenas with obstacles, any number of named rangefinders, simulated from a config."""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest

from arenaloc.arena import Arena
from arenaloc.config import load_config
from arenaloc.errors import ArenalocError, InputError
from arenaloc.estimator.batch import localize
from arenaloc.evaluation.metrics import accuracy
from arenaloc.io import load_log
from arenaloc.simulation import simulate_config

L_ROBOT_TOML = """
[arena]
outline = [[-1.2, -1.2], [1.2, -1.2], [1.2, 0.0], [0.0, 0.0], [0.0, 1.2], [-1.2, 1.2]]
obstacles = [[[-0.75, -0.45], [-0.45, -0.45], [-0.45, -0.15], [-0.75, -0.15]]]
""" + "".join(f"""
[[tof.sensors]]
stream = "{name}"
angle_deg = {angle}
lever_x_m = {lx}
lever_y_m = {ly}
noise_m = {noise}
""" for name, angle, lx, ly, noise in (("front", 0.0, 0.06, 0.0, 0.01), ("front_left", 72.0, 0.04, 0.04, 0.01),
                                       ("back_left", 144.0, 0.0, 0.05, 0.012), ("back_right", 216.0, -0.06, 0.0, 0.01),
                                       ("front_right", -72.0, 0.0, -0.05, 0.008)))


@pytest.fixture(scope="module")
def l_robot(tmp_path_factory):
    path = tmp_path_factory.mktemp("robot") / "l_robot.toml"
    path.write_text(L_ROBOT_TOML)
    return path


def test_contains_is_the_polygon_not_its_bounding_box(l_robot):
    arena = Arena.from_config(load_config(l_robot).arena)
    assert arena.bounds == (-1.2, 1.2, -1.2, 1.2)
    assert arena.contains(-0.6, 0.6) and arena.contains(0.6, -0.6)
    assert not arena.contains(0.6, 0.6)          # the missing quadrant of the L
    assert not arena.contains(-0.6, -0.3)        # inside the obstacle
    assert arena.contains(-0.3, -0.3) and not arena.contains(-0.3, -0.3, margin_m=0.2)  # 0.15 m from the obstacle
    assert not arena.contains(float("nan"), 0.0)
    rect = Arena.rectangle(-1, 1, -1, 1)
    assert rect.contains(0.9, 0.9) and not rect.contains(0.9, 0.9, margin_m=0.2)


def test_start_checks_use_the_polygon(l_robot):
    from arenaloc.estimator.start import Start

    config = load_config(l_robot)
    assert Start.parse("-0.6,0.6,0", config).pose_m_rad[:2] == (-0.6, 0.6)
    for pose in ("0.6,0.6,0", "-0.6,-0.3,0"):  # the missing quadrant; inside the obstacle
        with pytest.raises(ArenalocError, match="not inside the arena walls"):
            Start.parse(pose, config)


def test_config_polygon_errors(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text("[arena]\noutline = [[0, 0], [1, 0]]\n")
    with pytest.raises(InputError, match="outline needs at least 3 vertices"):
        load_config(bad)
    bad.write_text("[arena]\nobstacles = [[[0, 0], [1, 0], [1, 1]]]\n")
    with pytest.raises(InputError, match="obstacles need an outline"):
        load_config(bad)
    bad.write_text('[[tof.sensors]]\nstream = "gyro"\nangle_deg = 0.0\n')
    with pytest.raises(InputError, match="names another stream"):
        load_config(bad)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_five_rangefinders_in_an_l_with_an_obstacle_localize(l_robot, seed):
    config = load_config(l_robot)
    log = simulate_config(config, "tour", seed=seed)
    assert sorted(log.rangefinders) == sorted(s.stream for s in config.tof.sensors)
    arena = Arena.from_config(config.arena)
    gt = log.ground_truth.position_m
    assert all(arena.contains(x, y, 0.2) for x, y in gt[::50, :2])
    est = localize(log, config, "gt", covariance="diag")
    rmse = accuracy(est.X, log.ground_truth).position_rmse_m
    assert rmse <= 0.015, f"seed {seed}: position RMSE {rmse * 100:.2f} cm"
    # Every sensor took part.
    from arenaloc.estimator.state import ACCEPTED, TOF

    d = est.diagnostics
    for index in range(5):
        assert np.count_nonzero((d["kind"] == TOF) & (d["sensor"] == index) & (d["reason"] == ACCEPTED)) > 100


def test_simulate_config_cli_writes_the_rehearsal(l_robot, tmp_path):
    out = tmp_path / "rehearsal.csv"
    proc = subprocess.run([sys.executable, "-m", "arenaloc", "simulate", "tour", "--config", str(l_robot),
                           "--duration", "30", "-o", str(out)], capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr
    log = load_log(out, load_config(l_robot))
    assert {"front", "front_left", "back_left", "back_right", "front_right"} <= set(log.streams)
    proc = subprocess.run([sys.executable, "-m", "arenaloc", "simulate", "circuit", "--config", str(l_robot),
                           "-o", str(tmp_path / "never.csv")], capture_output=True, text=True)
    assert proc.returncode == 2 and "use 'tour'" in proc.stderr and "Traceback" not in proc.stderr


def test_blind_start_in_the_l_arena(l_robot, tmp_path):
    """A blind start in the L arena: the pose found from the first ranges is free space, within 5 cm of the truth."""
    base = load_config(l_robot)
    log = simulate_config(base, "tour", seed=1)
    x, y = log.ground_truth.position_m[0, :2]
    cfg_path = tmp_path / "blind.toml"
    cfg_path.write_text(L_ROBOT_TOML + f"\n[init]\nblind_region_m = [{x - 0.3}, {x + 0.3}, {y - 0.3}, {y + 0.3}]\n")
    config = load_config(cfg_path)
    est = localize(log, config, "blind", covariance="none")
    arena = Arena.from_config(config.arena)
    assert arena.contains(est.x0[0], est.x0[1], config.arena.margin_m)
    assert np.hypot(est.x0[0] - x, est.x0[1] - y) < 0.05


def test_mat_output_refuses_rangefinders_it_cannot_hold(l_robot, tmp_path):
    proc = subprocess.run([sys.executable, "-m", "arenaloc", "simulate", "tour", "--config", str(l_robot),
                           "--duration", "40", "-o", str(tmp_path / "x.mat")], capture_output=True, text=True)
    assert proc.returncode == 2 and "Sensor_ToF1..3" in proc.stderr and "write .csv" in proc.stderr
    assert not (tmp_path / "x.mat").exists()
