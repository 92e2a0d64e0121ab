"""Any robot: polygon arenas with obstacles, any number of named rangefinders, simulated from a config."""

from __future__ import annotations

import numpy as np
import pytest

from arenaloc.arena import Arena
from arenaloc.config import load_config
from arenaloc.errors import ArenalocError, InputError
from arenaloc.estimator.batch import localize
from arenaloc.evaluation.metrics import accuracy
from arenaloc.io import load_log
from arenaloc.simulation import simulate_config

from .conftest import arenaloc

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


def _circle(n: int) -> str:
    return ", ".join(f"[{np.cos(t):.9f}, {np.sin(t):.9f}]" for t in np.linspace(0, 2 * np.pi, n + 1)[:-1])


@pytest.mark.parametrize("arena, message", [
    ("outline = [[-1, 0], [0, 0], [1, 0]]", "encloses no area"),  # collinear: the start search hung
    ("outline = [[0, 0], [2, 2], [2, 0], [0, 1]]", "crosses itself"),
    ("outline = [[-1, -1], [1, 1], [1, -1], [-1, 1]]", "sides that cross"),  # a symmetric bowtie: the lobes cancel
    ("outline = [[-1, -1], [1, -1], [1, 1], [0, -2], [-1, 1]]", "crosses itself"),
    ("outline = [[0, 0], [1e308, 0], [0, 1]]", "vertices must be finite, within [+]-100 m"),  # was exit 70
    ("outline = [[-1, -1], [1, -1], [1, 1], [-1, 1]]\nobstacles = [[[0, 0], [0.4, 0.4], [0.4, 0], [0, 0.2]]]",
     "obstacles\\[0\\] crosses itself"),
    ("walls = [[0, 0, 1e308, 0], [0, 0, 0, 1]]", "coordinates must be finite"),
    (f"outline = [{_circle(20000)}]", "has 20000 vertices: at most 1000"),  # relocalization's grid search hung
])
def test_config_arena_geometry_is_validated(tmp_path, arena, message):
    bad = tmp_path / "bad.toml"
    bad.write_text(f"[arena]\n{arena}\n")
    with pytest.raises(InputError, match=message):
        load_config(bad)


def test_config_arena_of_many_vertices_within_the_limit_is_taken(tmp_path):
    good = tmp_path / "good.toml"
    good.write_text(f"[arena]\noutline = [{_circle(1000)}]\n")
    assert len(load_config(good).arena.outline) == 1000


@pytest.mark.slow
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
    arenaloc("simulate", "tour", "--config", str(l_robot), "--duration", "30", "-o", str(out))
    log = load_log(out, load_config(l_robot))
    assert {"front", "front_left", "back_left", "back_right", "front_right"} <= set(log.streams)
    proc = arenaloc("simulate", "circuit", "--config", str(l_robot), "-o", str(tmp_path / "never.csv"), check=False)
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
    proc = arenaloc("simulate", "tour", "--config", str(l_robot), "--duration", "40", "-o", str(tmp_path / "x.mat"),
                    check=False)
    assert proc.returncode == 2 and "Sensor_ToF1..3" in proc.stderr and "write .csv" in proc.stderr
    assert not (tmp_path / "x.mat").exists()


def _keep_inside(config, point, velocity=(0.0, 0.0)):
    """The state after the filter's keep-inside rule, from a position and velocity."""
    from arenaloc.estimator import rules
    from arenaloc.estimator.kernels import model_record

    p = model_record(config, Arena.from_config(config.arena).walls)[0]
    x = np.zeros(8)
    x[[0, 3]] = point
    x[[1, 4]] = velocity
    moved = rules.keep_inside_arena(x, p["x_min_m"], p["x_max_m"], p["y_min_m"], p["y_max_m"], p["walls"],
                                    p["wall_inward"], int(p["arena_sides"]), p["arena_margin_m"])
    return x, moved


def test_keep_inside_moves_to_the_nearest_point_of_free_space(l_robot):
    """Outside the L, in its missing quadrant, in the obstacle or within the margin of a wall: the
    position goes to the nearest point of free space (checked against a brute-force grid), and
    a position in free space stays where it is."""
    config = load_config(l_robot)
    arena, m = Arena.from_config(config.arena), config.arena.margin_m
    step = 0.01
    grid = np.mgrid[-1.2:1.2 + step:step, -1.2:1.2 + step:step].reshape(2, -1).T
    free = grid[[arena.contains(x, y, m) for x, y in grid]]
    rng = np.random.default_rng(5)
    points = np.vstack([rng.uniform(-1.5, 1.5, (300, 2)),
                        [[0.6, 0.6], [0.01, 0.01], [-0.6, -0.3], [-0.46, -0.3], [-1.3, -1.3], [1.3, 0.1],
                         [0.02, 0.6], [-1.18, 0.0]]])
    for point in points:
        x, moved = _keep_inside(config, point)
        inside = arena.contains(*point, m + 1e-9)
        assert moved != inside or not arena.contains(*point, m - 1e-9), point  # exactly at the margin: either
        if inside:
            assert np.array_equal(x[[0, 3]], point)
            continue
        assert arena.contains(x[0], x[3], m - 1e-6), (point, x[[0, 3]])
        shortest = np.hypot(*(free - point).T).min()
        assert np.hypot(x[0] - point[0], x[3] - point[1]) <= shortest + 1e-6, (point, x[[0, 3]], shortest)


def test_keep_inside_a_square_polygon_is_the_bounding_box_clamp(tmp_path):
    """Given as an outline, the default square is kept inside exactly as the box clamp keeps it:
    the same position, and the velocity into the wall stopped."""
    box = load_config(None)
    x0, x1, y0, y1 = Arena.from_config(box.arena).bounds
    square = tmp_path / "square.toml"
    square.write_text(f"[arena]\noutline = [[{x0!r}, {y0!r}], [{x1!r}, {y0!r}], [{x1!r}, {y1!r}], [{x0!r}, {y1!r}]]\n")
    polygon = load_config(square)
    rng = np.random.default_rng(1)
    for point, velocity in zip(rng.uniform(-1.6, 1.6, (400, 2)), rng.normal(0, 1, (400, 2))):
        xp, moved_p = _keep_inside(polygon, point, velocity)
        xb, moved_b = _keep_inside(box, point, velocity)
        assert moved_p == moved_b
        np.testing.assert_allclose(xp, xb, atol=1e-12)


@pytest.mark.slow
def test_the_estimate_stays_in_the_l_after_every_update(l_robot):
    """A wrong start in the L (its position guessed 1 m off, heading 90 deg off): every estimate
    row stays in free space, and the compiled filter agrees with the reference, reading by
    reading, to 1e-9 while they push the estimate back in."""
    from arenaloc.estimator.filter import Estimator
    from arenaloc.estimator.reference import ReferenceEstimator
    from arenaloc.estimator.start import Start

    config = load_config(l_robot)
    arena, m = Arena.from_config(config.arena), config.arena.margin_m
    log = simulate_config(config, "tour", seed=3)
    est = localize(log, config, Start.parse("-0.9,0.9,1.57", config), covariance="diag")
    assert all(arena.contains(x, y, m - 1e-6) for x, y in est.X[:, [0, 3]])
    fast, slow = Estimator(config, 0.0, (0.9, -0.9, 0.0)), ReferenceEstimator(config, 0.0, (0.9, -0.9, 0.0))
    rng = np.random.default_rng(2)
    pushed = 0
    for i in range(1, 600):
        t = 0.01 * i
        sensor, range_m = int(rng.integers(0, 5)), float(rng.uniform(0.1, 2.0))
        for e in (fast, slow):
            if i % 3:
                e.update_accel(t, (3.0, 2.0, 9.81))  # driving hard towards the missing quadrant
            else:
                e.update_tof(t, sensor, range_m)
        np.testing.assert_allclose(fast.x, slow.x, rtol=1e-9, atol=1e-9)
        np.testing.assert_allclose(fast.P, slow.P, rtol=1e-9, atol=1e-9 * float(np.abs(slow.P).max()))
        assert arena.contains(fast.x[0], fast.x[3], m - 1e-6), (t, fast.x[[0, 3]])
        pushed += not arena.contains(fast.x[0], fast.x[3], m + 1e-6)
    assert pushed > 10  # the rule was exercised: the estimate sat on the margin


def test_run_and_report_name_each_rangefinder_as_configured(l_robot, tmp_path):
    """Per-sensor figures and plots carry the config's names (front, back_left...), not tof1..tof5."""
    from arenaloc.estimator.state import TOF
    from arenaloc.evaluation.metrics import evaluate, sensor_name

    config = load_config(l_robot)
    log = simulate_config(config, "tour", seed=0)
    est = localize(log, config, "gt", covariance="full")
    names = tuple(s.stream for s in config.tof.sensors)
    assert est.tof_names == names and sensor_name(TOF, 4, names) == "front_right"
    ev = evaluate(est.X, est.P, log.ground_truth, log.t_s, est.diagnostics, tof_names=est.tof_names)
    tof_stats = [s for s in ev.sensors if s.kind == "tof"]
    assert {s.sensor for s in tof_stats} == set(names)
    assert all(s.readings > 100 for s in tof_stats)
    out = tmp_path / "rep"
    csv = tmp_path / "l.csv"
    from arenaloc.io.csv import write_csv_log

    write_csv_log(log, csv)
    proc = arenaloc("run", str(csv), "--config", str(l_robot), "-o", str(tmp_path / "est"), "--report", str(out),
                    "--json", check=False, cwd=tmp_path)
    assert proc.returncode in (0, 1), proc.stderr
    page = next(out.glob("*.html"), None)
    assert page is not None
    text = "".join(p.read_text() for p in out.glob("*.html"))
    assert "front_left" in text and "tof1" not in text


def test_calibration_fits_the_mounting_against_the_mapped_polygon(l_robot, tmp_path):
    """Calibrating in the L arena casts the beams against its walls and obstacle (not a fitted
    rectangle): from levers at zero, the five sensors' levers come back within 1 cm and their
    angles relative to the reference within 0.5 deg; the profile keeps the polygon."""
    import re

    from arenaloc.calibration.core import calibrate

    true = load_config(l_robot)
    zeroed = re.sub(r"lever_x_m = [-0-9.]+\nlever_y_m = [-0-9.]+", "lever_x_m = 0.0\nlever_y_m = 0.0", L_ROBOT_TOML)
    assert zeroed != L_ROBOT_TOML
    (tmp_path / "nominal.toml").write_text(zeroed)
    base = load_config(tmp_path / "nominal.toml")
    logs = [simulate_config(true, "tour", seed=s, duration_s=60.0) for s in (0, 1)]
    cal = calibrate(logs, base=base, leave_one_out=False)
    t = cal.tof
    assert t.geometry.segments is not None and t.well_conditioned, t.conditioning
    ref = t.angles_deg[0].value - true.tof.sensors[0].angle_deg
    for i, s in enumerate(true.tof.sensors):
        assert abs(t.lever_x_m[i].value - s.lever_x_m) < 0.01 and abs(t.lever_y_m[i].value - s.lever_y_m) < 0.01, s.stream
        assert abs(t.angles_deg[i].value - s.angle_deg - ref) < 0.5, s.stream
    assert all(a.median_abs_m < 0.01 for a in t.after)
    out = cal.to_config(base)
    assert out.arena.outline == true.arena.outline and out.arena.obstacles == true.arena.obstacles
