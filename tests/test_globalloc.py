"""Global localization (``--init global``): hypotheses, symmetry, ambiguity, accuracy after motion."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from .conftest import needs_data

from arenaloc.arena import Arena
from arenaloc.estimator.batch import run_estimator
from arenaloc.estimator.globalloc import (AmbiguityReason, Hypothesis, arena_rotations, choose, global_start,
                                          rotate_pose, same_pose)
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
        X = run_estimator(log, config, np.array(found.pose), blind=True, covariance="none").X
        i = int(np.searchsorted(log.t_s, 7.0))
        gt = log.ground_truth
        ok = same_pose((X[i, 0], X[i, 3], X[i, 6]), (gt.position_m[i, 0], gt.position_m[i, 1], gt.yaw_rad()[i]),
                       0.05, math.radians(5))
        assert ok or found.ambiguous, (k, truth)
        within += ok
    assert within >= 6


@needs_data
@pytest.mark.parametrize("name", ["task1_1"])
def test_real_log_global_start_matches_blind_up_to_symmetry(real_logs, name):
    from arenaloc.config import default_config
    from arenaloc.estimator.batch import localize
    from arenaloc.evaluation.metrics import accuracy

    config = default_config()
    log = real_logs[name]
    found = global_start(log, config)
    assert found.ambiguous and found.reason is AmbiguityReason.ARENA_SYMMETRY
    blind = localize(log, config, "blind", covariance="none")
    truth_like = [h for h in found.hypotheses if same_pose(h.pose, tuple(blind.x0), 0.05, math.radians(5))]
    assert truth_like, "the blind start is among the global hypotheses"
    X = run_estimator(log, config, np.array(truth_like[0].pose), blind=True, covariance="none").X
    assert accuracy(X, log.ground_truth).position_rmse_m <= accuracy(blind.X, log.ground_truth).position_rmse_m + 0.001
