"""Global localization (``--init global``): hypotheses, symmetry, ambiguity, accuracy after motion."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from .conftest import TASK_LOGS, needs_data, slow_except

from arenaloc.arena import Arena
from arenaloc.estimator.batch import global_start, run_estimator
from arenaloc.estimator.globalloc import (RIDGE_STEP_M, AmbiguityReason, Hypothesis, arena_rotations, choose,
                                          ridge_direction, rotate_pose, same_pose, start_hypotheses,
                                          too_many_assignments, wall_assignment_seeds)
from arenaloc.estimator.init import start_window
from arenaloc.estimator.start import Start, StartKind
from arenaloc.simulation import matched_config
from arenaloc.simulation.scenarios import simulate_config

BOX = ((0.35, 0.45), (0.65, 0.45), (0.65, 0.75), (0.35, 0.75))
SQUARE = ((-1.2, -1.2), (1.2, -1.2), (1.2, 1.2), (-1.2, 1.2))


def _box_config():
    config = matched_config()
    return config.model_copy(update={"arena": config.arena.model_copy(update={"outline": SQUARE, "obstacles": (BOX,)})})


def _random_starts(arena: Arena, n: int, seed: int) -> list[tuple[float, float, float]]:
    rng = np.random.default_rng(seed)
    out = []
    while len(out) < n:
        x, y = rng.uniform(-1.2, 1.2), rng.uniform(-1.2, 1.2)
        if arena.contains(x, y, 0.25):
            out.append((x, y, rng.uniform(-math.pi, math.pi)))
    return out


def test_parse_global_start():
    start = Start.parse("global", matched_config())
    assert start.kind is StartKind.GLOBAL and start.label == "global" and start == Start.global_()


def test_arena_rotations_square_and_broken_symmetry():
    square = Arena.rectangle(-1.2, 1.2, -1.2, 1.2)
    assert [round(math.degrees(a)) for _, _, a in arena_rotations(square)] == [90, 180, 270]
    assert arena_rotations(Arena.rectangle(-1.2, 1.2, -1.0, 1.0)) == [(0.0, 0.0, math.pi)]
    assert arena_rotations(Arena.from_config(_box_config().arena)) == []
    p = rotate_pose((0.3, -0.5, 0.1), arena_rotations(square)[0])
    assert np.allclose(p, (0.5, 0.3, 0.1 + math.pi / 2))


def test_choose_reports_close_scores_as_ambiguous_and_clear_winner_not():
    arena = Arena.from_config(_box_config().arena)
    a, b = Hypothesis(0.0, 0.0, 0.0, 0.0), Hypothesis(0.5, -0.3, 1.0, -0.1)
    close = choose([a, b], [1.2, 1.0], arena)
    assert close.ambiguous and close.reason is AmbiguityReason.SCORES_CLOSE and close.pose == b.pose
    clear = choose([a, b], [1.0, 9.0], arena)
    assert not clear.ambiguous and clear.pose == a.pose and clear.hypotheses[1].tof_nis == 9.0


def test_choose_reports_eliminated_hypotheses_after_the_finalists():
    arena = Arena.from_config(_box_config().arena)
    a, b, c = Hypothesis(0.0, 0.0, 0.0, 0.0), Hypothesis(0.5, -0.3, 1.0, -0.1), Hypothesis(-0.5, 0.3, 2.0, -0.2)
    # c scored 1.5 on the short run (out), a and b 3.0 and 1.0 on the long one.
    found = choose([a, b], [3.0, 1.0], arena, eliminated=[(c, 1.5)])
    assert [h.pose for h in found.hypotheses] == [b.pose, a.pose, c.pose] and not found.ambiguous
    alone = choose([a], [3.0], arena, eliminated=[(c, 1.5)])
    assert not alone.ambiguous and alone.pose == a.pose and alone.hypotheses[1].tof_nis == 1.5


def _window(config, log):
    sensors, medians, means, counts = start_window(log, config)
    std = np.array([config.tof.sensors[i].noise_m for i in sensors]) / np.sqrt(counts)
    return sensors, medians, std


def test_a_start_with_every_beam_on_walls_of_one_axis_is_a_ridge_sampled_densely():
    """At 33 degrees in the square arena at (0.31, -0.42) all three beams meet the y walls: the
    ranges say nothing about x between about 0 and 0.69 m (where a beam reaches a corner), so the
    bank must hold a family of poses every RIDGE_STEP_M along that stretch, not one guessed point."""
    config = matched_config()
    truth = (0.31, -0.42, math.radians(33.0))
    log = simulate_config(config, "tour", seed=3, duration_s=12.0, start_pose=truth)
    arena = Arena.from_config(config.arena)
    sensors, _, std = _window(config, log)
    direction = ridge_direction(config, arena.walls, sensors, std, truth)
    assert direction is not None and abs(direction[0]) == pytest.approx(1.0, abs=1e-9)
    # Off the ridge, a start the beams pin down along both axes (one beam on an x wall).
    assert ridge_direction(config, arena.walls, sensors, std, (0.9, -0.42, math.radians(33.0))) is None
    hypotheses = start_hypotheses(log, config)
    on_line = [h for h in hypotheses if same_pose(h.pose, truth, 0.7, math.radians(1)) and abs(h.y_m - truth[1]) < 0.01]
    family = [h for h in on_line if h.ridge is not None]
    assert len({h.ridge for h in family}) == 1 and len(family) >= 12
    xs = np.sort([h.x_m for h in family])
    assert np.allclose(np.diff(xs), RIDGE_STEP_M, atol=1e-9)
    # The ridge ends near x = 0 and x = 0.69 (fits there put a beam on a corner): each end is within
    # half a step of a sample, and no gap is wider than a step.
    everywhere = np.sort([h.x_m for h in on_line])
    assert everywhere[0] < 0.02 and everywhere[-1] > 0.67 and np.max(np.diff(everywhere)) <= RIDGE_STEP_M + 1e-9
    assert min(abs(xs - truth[0])) <= RIDGE_STEP_M / 2 + 1e-9
    assert json.loads(json.dumps(family[0].to_dict()))["ridge"] == family[0].ridge


def test_wall_assignment_seeds_find_a_start_the_fit_grid_misses():
    """A start in the box arena whose basin none of the 3 x 3 x 24 multi-start fits reaches (found
    by benchmarks/global_start.py --arena box, pose 1): the wall-assignment seeds put it in the bank."""
    config = _box_config()
    truth = (0.5508, 0.1047, math.radians(156.63))
    log = simulate_config(config, "tour", seed=1, duration_s=12.0, start_pose=truth)
    sensors, medians, _ = _window(config, log)
    seeds = wall_assignment_seeds(config, Arena.from_config(config.arena).walls, sensors, medians)
    assert any(same_pose(q, truth, 0.05, math.radians(3)) for q in seeds)
    assert any(same_pose(h.pose, truth, 0.01, math.radians(0.5)) for h in start_hypotheses(log, config))


def test_wall_assignment_seeds_batched_are_the_seeds_at_once(monkeypatch):
    """A few headings at a time (memory bounded whatever the arena) gives the seeds of all at once, in order."""
    from arenaloc.estimator import globalloc

    config = _box_config()
    log = simulate_config(config, "tour", seed=1, duration_s=12.0, start_pose=(0.5508, 0.1047, math.radians(156.63)))
    sensors, medians, _ = _window(config, log)
    walls = Arena.from_config(config.arena).walls
    monkeypatch.setattr(globalloc, "ASSIGNMENT_BATCH", 10**12)
    at_once = wall_assignment_seeds(config, walls, sensors, medians)
    monkeypatch.setattr(globalloc, "ASSIGNMENT_BATCH", 7)
    assert at_once and wall_assignment_seeds(config, walls, sensors, medians) == at_once


def test_global_start_in_an_arena_of_too_many_walls_is_refused_not_run_out_of_memory():
    """Every assignment of 100 walls to 3 beams at 360 headings (3.6e8) had asked for 8 GB at once, and
    1000 walls were killed for memory: a one-line error naming the count and the way out, at once."""
    from arenaloc.errors import ArenalocError

    config = matched_config()
    a = 2 * np.pi * np.arange(100) / 100
    circle = tuple((1.2 * math.cos(t), 1.2 * math.sin(t)) for t in a)
    log = simulate_config(config, "still", seed=0, duration_s=3.0)
    config = config.model_copy(update={"arena": config.arena.model_copy(update={"outline": circle})})
    with pytest.raises(ArenalocError, match=r"100 walls to its 3 beams .*3\.6e\+08 tries; at most 5e\+07, 51 walls "
                                            r"for 3 beams\): simplify the arena or give the start"):
        start_hypotheses(log, config)
    # The seeds refuse by the same rule for a caller that did not ask first, before allocating anything.
    walls = Arena.from_config(config.arena).walls
    with pytest.raises(ValueError, match=r"would try every assignment of the arena's 100 walls .*51 walls for 3 beams"):
        wall_assignment_seeds(config, walls, [0, 1, 2], np.ones(3))
    assert too_many_assignments(51, 3) is None and too_many_assignments(52, 3) is not None


def test_square_arena_start_is_ambiguous_by_symmetry_with_truth_among_hypotheses():
    config = matched_config()
    truth = (0.31, -0.42, math.radians(33.0))
    log = simulate_config(config, "tour", seed=3, duration_s=12.0, start_pose=truth)
    found = global_start(log, config)
    assert any(same_pose(h.pose, truth, 0.05, math.radians(5)) for h in found.hypotheses)
    assert found.ambiguous and found.reason is AmbiguityReason.ARENA_SYMMETRY
    images = [rotate_pose(truth, r) for r in arena_rotations(Arena.from_config(config.arena))]
    assert all(any(same_pose(h.pose, p, 0.05, math.radians(5)) for h in found.hypotheses) for p in images)
    d = json.loads(json.dumps(found.to_dict()))
    assert d["ambiguous"] is True and d["reason"] == "arena_symmetry" and len(d["hypotheses"]) >= 4


@pytest.mark.slow
def test_random_global_starts_in_an_asymmetric_arena():
    """The benchmark's bars (benchmarks/global_start.py) on 8 poses: truth always among the hypotheses,
    never wrong without saying ambiguous, and within 5 cm / 5 deg after 5 s of motion in most."""
    config = _box_config()
    arena = Arena.from_config(config.arena)
    within = 0
    for k, truth in enumerate(_random_starts(arena, 8, seed=11)):
        log = simulate_config(config, "tour", seed=500 + k, duration_s=12.0, start_pose=truth)
        found = global_start(log, config)
        assert any(same_pose(h.pose, truth, 0.05, math.radians(5)) for h in found.hypotheses), (k, truth)
        est = run_estimator(log, config, np.array(found.pose), blind=True, covariance="none",
                            heading_std_rad=found.heading_std_rad)
        i = int(np.searchsorted(log.t_s, 7.0))
        gt = log.ground_truth
        # The arena heading is the sensors' (the start defines its frame, as a blind start does).
        heading = est.X[i, 6] + est.frame_yaw_rad[i]
        ok = same_pose((est.X[i, 0], est.X[i, 3], heading), (gt.position_m[i, 0], gt.position_m[i, 1], gt.yaw_rad()[i]),
                       0.05, math.radians(5))
        assert ok or found.ambiguous, (k, truth)
        within += ok
    assert within >= 7  # measured 8


@needs_data
@pytest.mark.parametrize("name", slow_except(TASK_LOGS, "task2_2"))
def test_real_log_global_start_matches_blind_up_to_symmetry(real_logs, name):
    """In the square arena every real start is ambiguous by symmetry; the blind start is one of the
    reported hypotheses (finalists sit at their heading posterior's mean and are moved by their own
    scoring runs, as blind candidates are), and the run from it is the blind run."""
    from arenaloc.config import default_config
    from arenaloc.estimator.batch import localize
    from arenaloc.evaluation.metrics import accuracy

    config = default_config()
    log = real_logs[name]
    found = global_start(log, config)
    assert found.ambiguous and found.reason is AmbiguityReason.ARENA_SYMMETRY
    blind = localize(log, config, "blind", covariance="none")
    # Not bit-equal: the two heading posteriors start from different fits, so their heading grids
    # differ by a fraction of a 0.05 degree step, and the positions by up to half a step's worth.
    truth_like = [h for h in found.hypotheses if same_pose(h.pose, tuple(blind.x0), 0.001, math.radians(0.05))]
    assert truth_like, "the blind start is among the global hypotheses"
    X = run_estimator(log, config, np.array(truth_like[0].pose), blind=True, covariance="none",
                      heading_std_rad=truth_like[0].heading_std_rad).X
    a, b = accuracy(X, log.ground_truth), accuracy(blind.X, log.ground_truth)
    assert a.position_rmse_m == pytest.approx(b.position_rmse_m, abs=5e-5)
    assert a.yaw_aligned_rmse_deg == pytest.approx(b.yaw_aligned_rmse_deg, abs=0.01)
    # The chosen pose is an image of the blind start under the arena's rotation symmetry (the
    # measured arena is square to 0.4 mm).
    rotations = [(0.0, 0.0, 0.0)] + arena_rotations(Arena.from_config(config.arena))
    assert any(same_pose(rotate_pose(found.pose, r), tuple(blind.x0), 0.002, math.radians(0.1)) for r in rotations)
