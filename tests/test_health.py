"""Filter health: the divergence detector reports, and relocalization recovers, moving or still."""

from __future__ import annotations

import math

import numpy as np
import pytest

from arenaloc.config import EstimatorConfig, default_config
from arenaloc.estimator.batch import apply_event, events_from_log, localize
from arenaloc.estimator.common import initial_covariance
from arenaloc.estimator.filter import Estimator
from arenaloc.estimator.globalloc import AmbiguityReason
from arenaloc.estimator.health import DivergenceEpisode, _relative_poses, divergence_episodes
from arenaloc.estimator.init import pose_from_truth
from arenaloc.estimator.reference import ReferenceEstimator
from arenaloc.estimator.state import (AX, AY, COVARIANCE_REPAIRED, CONVERGED, DIVERGING, FRAME_YAW, HEALTH,
                                      REINITIALISED, RELOCALIZATION_AMBIGUOUS, TOF, VX, VY, X, Y, YAW)
from arenaloc.faults import gyro_bias_step, kidnap_state, spurious_tof
from arenaloc.simulation import simulate, simulate_config

from .conftest import TASK_LOGS, assert_same_estimate, needs_data, slow_except


def _with_relocalize(config: EstimatorConfig, on: bool = True) -> EstimatorConfig:
    return config.model_copy(update={"health": config.health.model_copy(update={"relocalize": on})})


def _asymmetric(config: EstimatorConfig) -> EstimatorConfig:
    """An L-shaped arena (the shipped square less a quadrant): no rotation maps it onto itself."""
    arena = config.arena.model_copy(update={"outline": ((-1.2, -1.2), (1.2, -1.2), (1.2, 0.0), (0.0, 0.0), (0.0, 1.2),
                                                        (-1.2, 1.2))})
    return config.model_copy(update={"arena": arena})


def _kidnapped_run(config: EstimatorConfig, kick_yaw_deg: float, kick_m: float = 0.0, kick_at_s: float = 5.0,
                   estimator: type = Estimator, log=None):  # noqa: ANN001 - SensorLog
    """A simulated robot (standing still by default); at ``kick_at_s`` the filter is kidnapped
    (:func:`arenaloc.faults.kidnap_state`: turned ``kick_yaw_deg``, moved ``kick_m`` towards the centre).

    Returns the health events ``(t_s, reason)``, the final position and heading errors, the final
    state, and the estimator.
    """
    log = simulate("still", seed=0, duration_s=20.0) if log is None else log
    events = events_from_log(log, config)
    clock = log.physical_time(log.t_s)
    # A blind start: the sensors' frame is the frame, so the heading has no second state to hide in.
    est = estimator(config, float(clock[0]), pose_from_truth(log), initial_covariance(config, blind=True))
    est.diagnostics = []  # the reference filter keeps its diagnostics only when given a list
    health, kicked = [], False
    for j in range(len(events)):
        apply_event(est, events, j)
        if not kicked and events.t_s[j] > kick_at_s:
            x, P = np.array(est.x), np.array(est.P)
            kidnap_state(x, P, (0.0, 0.0), kick_m, math.radians(kick_yaw_deg))
            est.x, est.P = x, P
            kicked = True
        health += [(float(events.t_s[j]), e.reason) for e in getattr(est, "health_events", ())]
    if isinstance(est, ReferenceEstimator):
        health = [(d.t_s, d.reason) for d in est.diagnostics if d.kind == HEALTH]
    x, _ = est.state_at(float(clock[-1]))
    gt = log.ground_truth
    pos_err = float(np.hypot(x[0] - gt.position_m[-1, 0], x[3] - gt.position_m[-1, 1]))
    yaw_err = float(np.degrees(abs(np.angle(np.exp(1j * (x[6] - gt.yaw_rad()[-1]))))))
    return health, pos_err, yaw_err, x, est


def test_a_knocked_off_heading_is_reported_and_stays_lost_without_recovery():
    health, pos_err, yaw_err, _, _ = _kidnapped_run(_with_relocalize(default_config(), False), 30.0)
    assert [r for _, r in health] == [DIVERGING]
    assert 5.0 < health[0][0] < 5.0 + 3.0  # within sustain_s (1 s) and the mean's rise
    assert pos_err > 0.1 or yaw_err > 10.0, (pos_err, yaw_err)  # what recovery is for


def test_in_the_square_arena_a_kidnap_is_reported_ambiguous_not_guessed():
    """Standing still in the shipped square, kidnapped 0.25 m and 30 degrees: the pose and its images
    under the square's rotations read the same ranges, and one pose's three beams fit other poses
    too (not images of it), which the memory of the heading does not decide among: every search
    says so and resets nothing."""
    health, pos_err, yaw_err, _, est = _kidnapped_run(default_config(), 30.0, kick_m=0.25)
    reasons = [r for _, r in health]
    assert REINITIALISED not in reasons, health
    assert RELOCALIZATION_AMBIGUOUS in reasons, health
    searches = [r for r in est.relocalizations if r.ambiguous]
    assert searches and all(r.reason is AmbiguityReason.ARENA_SYMMETRY or len(r.hypotheses) > 1 for r in searches)
    symmetric = [r for r in searches if r.reason is AmbiguityReason.ARENA_SYMMETRY]
    assert symmetric, [r.reason for r in searches]
    gt = simulate("still", seed=0, duration_s=20.0).ground_truth
    truth = gt.position_m[-1, :2]
    for r in symmetric:  # the true pose is one of those reported
        assert min(math.hypot(h.x_m - truth[0], h.y_m - truth[1]) for h in r.hypotheses) < 0.03, r.hypotheses


@pytest.fixture(scope="module")
def square_tour_kidnap():
    """A drive in the shipped square, kidnapped 0.5 m and 60 degrees halfway; every search's arguments."""
    from arenaloc.estimator import health as health_module
    from arenaloc.faults import kidnapped_run

    config = default_config()
    log = simulate_config(config, "tour", seed=1, duration_s=30.0)
    calls, original = [], health_module.relocalize

    def spy(config, walls, x, P, recent, t_s, trusted=None):  # noqa: ANN001, ANN202
        calls.append((config, walls, x.copy(), P.copy(), recent.copy(), t_s, np.array(trusted)))
        return original(config, walls, x, P, recent, t_s, trusted)

    health_module.relocalize = spy
    try:
        run = kidnapped_run(log, config)
    finally:
        health_module.relocalize = original
    return log, run, calls


def test_moving_in_the_square_arena_the_filter_memory_tells_the_images_apart(square_tour_kidnap):
    """The search finds the pose and its 90-degree images equally likely; the last trusted pose and
    the gyro since pick the one it came from: back within 5 cm within 3 s (issue 16's bar)."""
    from arenaloc.bench import recovery_time_s
    from arenaloc.evaluation.metrics import position_error_m

    log, run, _ = square_tour_kidnap
    err = position_error_m(run.X, log.ground_truth)
    assert np.nanmax(err[log.t_s > run.kidnap_s]) > 0.3  # it was lost
    applied = [r for r in run.relocalizations if r.applied]
    assert applied and applied[0].by_memory, run.relocalizations
    assert any(h.symmetric_to_chosen for h in applied[0].hypotheses), applied[0].hypotheses
    assert recovery_time_s(log.t_s, err, run.kidnap_s) <= 3.0


def test_a_memory_older_than_the_trusted_span_stays_ambiguous(square_tour_kidnap):
    """The same search with the last trusted pose made older than TRUSTED_SPAN_S: the gyro's
    integral over so long vouches for nothing, so the images stay ambiguous and nothing is reset."""
    from arenaloc.estimator import health as health_module
    from arenaloc.estimator.kernels import TRUSTED_T

    _, run, calls = square_tour_kidnap
    k = next(i for i, r in enumerate(run.relocalizations) if r.by_memory)
    config, walls, x, P, recent, t_s, trusted = calls[k]
    fresh = health_module.relocalize(config, walls, x.copy(), P.copy(), recent, t_s, trusted)
    assert fresh.applied and fresh.by_memory
    stale = trusted.copy()
    stale[TRUSTED_T] = t_s - health_module.TRUSTED_SPAN_S - 0.1
    x_stale, P_stale = x.copy(), P.copy()
    found = health_module.relocalize(config, walls, x_stale, P_stale, recent, t_s, stale)
    assert found.ambiguous and found.reason is AmbiguityReason.ARENA_SYMMETRY, found
    np.testing.assert_array_equal(x_stale, x)
    np.testing.assert_array_equal(P_stale, P)
    assert health_module.relocalize(config, walls, x.copy(), P.copy(), recent, t_s).ambiguous  # no memory


def test_a_search_against_the_largest_outline_allowed_takes_about_a_second(square_tour_kidnap):
    """A relocalization's grid against a 1000-sided outline (the most an outline may have) cast every
    ray against every wall: 11 s a search, 107 s for task1_1 diverging in a circle traced so. The
    boxed ray cast finds the same seeds in a tenth of it."""
    import time

    from arenaloc.arena import Arena
    from arenaloc.estimator import health as health_module

    _, _, calls = square_tour_kidnap
    config, square, x, P, recent, t_s, trusted = calls[0]
    a = 2 * np.pi * np.arange(1000) / 1000
    walls = np.ascontiguousarray(Arena.polygon(np.column_stack([1.2 * np.cos(a), 1.2 * np.sin(a)])).walls)
    health_module.relocalize(config, square, x.copy(), P.copy(), recent, t_s, trusted)  # compiled
    start = time.perf_counter()
    health_module.relocalize(config, walls, x.copy(), P.copy(), recent, t_s, trusted)
    assert time.perf_counter() - start < 4.0


@pytest.fixture(scope="module")
def asymmetric_tour():
    config = _asymmetric(default_config())
    return config, simulate_config(config, "tour", seed=1, duration_s=30.0)


@pytest.mark.slow
def test_a_moving_robot_kidnapped_in_an_asymmetric_arena_relocalizes(asymmetric_tour):
    """0.5 m and 60 degrees mid-drive, in an L-shaped arena: back within 5 cm (2.6 s on this drive)."""
    from arenaloc.bench import recovery_time_s
    from arenaloc.evaluation.metrics import position_error_m
    from arenaloc.faults import kidnapped_run

    config, log = asymmetric_tour
    run = kidnapped_run(log, config)
    err = position_error_m(run.X, log.ground_truth)
    assert np.nanmax(err[log.t_s > run.kidnap_s]) > 0.3  # it was lost
    assert any(r.applied for r in run.relocalizations), run.relocalizations
    recovery = recovery_time_s(log.t_s, err, run.kidnap_s)
    assert recovery < 5.0, (recovery, [(r.t_s, r.outcome) for r in run.relocalizations])


@pytest.fixture(scope="module")
def asymmetric_kidnap(asymmetric_tour):
    """The compiled filter kidnapped 0.5 m and 60 degrees at 15 s of the L-arena drive, and each
    applied reset's time, state and covariance (recorded by a spy on the search, which changes nothing)."""
    from arenaloc.estimator import health as health_module

    config, log = asymmetric_tour
    checks = []
    original = health_module.relocalize

    def spy(config, walls, x, P, recent, t_s, trusted=None):  # noqa: ANN001, ANN202
        found = original(config, walls, x, P, recent, t_s, trusted)
        if found.applied:
            checks.append((t_s, x.copy(), P.copy()))
        return found

    health_module.relocalize = spy
    try:
        run = _kidnapped_run(config, 60.0, kick_m=0.5, kick_at_s=15.0, log=log)
    finally:
        health_module.relocalize = original
    return run, checks


def test_compiled_and_reference_agree_through_a_relocalization(asymmetric_tour, asymmetric_kidnap):
    config, log = asymmetric_tour
    fast = asymmetric_kidnap[0]
    slow = _kidnapped_run(config, 60.0, kick_m=0.5, kick_at_s=15.0, log=log, estimator=ReferenceEstimator)
    assert REINITIALISED in [r for _, r in fast[0]], fast[0]
    assert [r for _, r in fast[0]] == [r for _, r in slow[0]]
    np.testing.assert_allclose([t for t, _ in fast[0]], [t for t, _ in slow[0]], rtol=0, atol=1e-12)
    np.testing.assert_allclose(fast[3], slow[3], rtol=0, atol=1e-9)
    assert [r.outcome for r in fast[4].relocalizations] == [r.outcome for r in slow[4].relocalizations]


def test_compiled_and_reference_agree_through_a_relocalization_by_memory(square_tour_kidnap):
    """In the square the reset needs the last trusted pose: both filters keep and integrate it alike."""
    log = square_tour_kidnap[0]
    config = default_config()
    fast = _kidnapped_run(config, 60.0, kick_m=0.5, kick_at_s=15.0, log=log)
    slow = _kidnapped_run(config, 60.0, kick_m=0.5, kick_at_s=15.0, log=log, estimator=ReferenceEstimator)
    assert any(r.by_memory for r in fast[4].relocalizations), fast[4].relocalizations
    assert [r for _, r in fast[0]] == [r for _, r in slow[0]]
    np.testing.assert_allclose(fast[3], slow[3], rtol=0, atol=1e-9)
    assert [(r.outcome, r.by_memory) for r in fast[4].relocalizations] == \
        [(r.outcome, r.by_memory) for r in slow[4].relocalizations]


def test_the_restarted_covariance_covers_the_error(asymmetric_tour, asymmetric_kidnap):
    """Right after each reset, the pose error is inside the restarted covariance's 99.9% ellipsoid."""
    _, log = asymmetric_tour
    checks = asymmetric_kidnap[1]
    assert checks
    clock = log.physical_time(log.t_s)
    gt = log.ground_truth
    for t_s, x, P in checks:
        i = int(np.searchsorted(clock, t_s))
        e = np.array([x[X] - gt.position_m[i, 0], x[Y] - gt.position_m[i, 1],
                      math.remainder(x[YAW] + x[FRAME_YAW] - gt.yaw_rad()[i], 2 * math.pi)])
        J = np.zeros((3, 10))
        J[0, X] = J[1, Y] = J[2, YAW] = J[2, FRAME_YAW] = 1.0
        nees = float(e @ np.linalg.solve(J @ P @ J.T, e))
        assert nees < 16.27, (t_s, e, nees)  # chi2(3) at 99.9%


def test_kidnap_state_moves_the_belief_as_a_rigid_body():
    x = np.zeros(10)
    x[X], x[Y], x[YAW], x[VX], x[VY], x[AX], x[AY] = 0.8, 0.0, 0.3, 0.2, -0.1, 0.05, 0.02
    P = np.diag(np.arange(1.0, 11.0))
    before = x.copy()
    kidnap_state(x, P, (0.0, 0.0))
    assert math.hypot(x[X] - 0.3, x[Y]) < 1e-12  # 0.5 m towards the centre
    assert x[YAW] == pytest.approx(0.3 + math.radians(60.0))

    def body(state, a, b):  # noqa: ANN001, ANN202
        c, s = math.cos(state[YAW]), math.sin(state[YAW])
        return c * state[a] + s * state[b], -s * state[a] + c * state[b]

    for a, b in ((VX, VY), (AX, AY)):
        np.testing.assert_allclose(body(x, a, b), body(before, a, b), atol=1e-12)
    assert np.allclose(P, P.T) and np.linalg.eigvalsh(P).min() > 0


def test_relative_poses_integrate_an_arc():
    """Constant forward speed and yaw rate: the earlier poses lie on the circle behind the latest one."""
    v, w = 0.3, 0.8
    t = np.linspace(0.0, 0.5, 21)
    rows = np.column_stack([t, np.zeros_like(t), np.ones_like(t), np.full_like(t, v), np.zeros_like(t),
                            np.full_like(t, w)])
    body, dpsi = _relative_poses(rows)
    age = t[-1] - t
    np.testing.assert_allclose(dpsi, -w * age, atol=1e-12)
    radius = v / w  # the circle's centre is at (0, radius) in the latest pose's frame
    expected = np.column_stack([-radius * np.sin(w * age), radius * (1.0 - np.cos(w * age))])
    np.testing.assert_allclose(body, expected, atol=1e-4)


@pytest.fixture(scope="module")
def healthy_runs():
    """``run(scenario, seed, init)``: the shipped profile's estimate of a simulated run, each run once
    per module (the healthy-run and the covariance-repair checks read the same ``gt`` runs)."""
    sims, runs = {}, {}

    def run(scenario: str, seed: int, init: str):  # noqa: ANN202 - Estimate
        if (scenario, seed) not in sims:
            sims[scenario, seed] = simulate(scenario, seed=seed)
        if (scenario, seed, init) not in runs:
            runs[scenario, seed, init] = localize(sims[scenario, seed], default_config(), init)
        return runs[scenario, seed, init]

    return run


@pytest.mark.parametrize("scenario", ["circuit", "straight", "spin", "random", "still"])
def test_no_alarm_and_no_relocalization_on_healthy_simulated_runs(scenario, healthy_runs):
    for seed in range(3):
        est = healthy_runs(scenario, seed, "gt")
        assert not np.any(est.diagnostics["kind"] == HEALTH), (scenario, seed)
        assert est.relocalizations == (), (scenario, seed)


def test_divergence_episodes_pair_events():
    # ToF rows with innovations 1, 3 and 2 sigma at 2.5, 4.5 and 6 s; health events in between.
    nan = np.nan
    d = {"t_s": np.array([1.0, 2.0, 2.5, 3.0, 4.0, 4.5, 5.0, 6.0]),
         "kind": np.array([TOF, HEALTH, TOF, HEALTH, HEALTH, TOF, HEALTH, TOF]),
         "reason": np.array([0, DIVERGING, 8, CONVERGED, DIVERGING, 0, REINITIALISED, 0]),
         "z": np.array([1.0, 7.0, 2.0, 2.0, 9.0, 4.0, 8.0, 3.0]),
         "h": np.array([1.0, nan, 1.0, nan, nan, 1.0, nan, 1.0]),
         "S": np.array([1.0, nan, 1.0, nan, nan, 1.0, nan, 1.0])}
    assert divergence_episodes(d) == [DivergenceEpisode(2.0, 3.0, 1.0, "converged"),
                                      DivergenceEpisode(4.0, 5.0, 9.0, "re-initialised")]
    d["reason"][6], d["kind"][6] = 0, TOF  # no re-initialisation: open until the end
    assert divergence_episodes(d, end_s=6.5) == [DivergenceEpisode(2.0, 3.0, 1.0, "converged"),
                                                 DivergenceEpisode(4.0, 6.5, 6.5, "end of run")]  # median of 9 and 4


@needs_data
@pytest.mark.parametrize("name", TASK_LOGS)
def test_no_false_alarm_on_real_logs_clean_or_with_spurious_ranges(real_logs, name):
    config = default_config()
    for log in (real_logs[name], spurious_tof(real_logs[name])):
        est = localize(log, config)
        assert est.divergence_episodes() == [], log.name
        assert est.relocalizations == (), log.name
        assert est.covariance_repairs == 0, log.name


@pytest.fixture(scope="module")
def stepped_task2_1(real_logs):
    """task2_1 with +0.1 rad/s of gyro bias from halfway, and the shipped profile's estimate of it."""
    stepped = gyro_bias_step(real_logs["task2_1"], step_radps=0.1)
    return stepped, localize(stepped, default_config())


@needs_data
def test_a_gyro_step_too_big_to_track_is_reported(real_logs, stepped_task2_1):
    """+0.1 rad/s halfway through task2_1 (5.7 deg/s: far beyond the bias random walk) loses the filter: flagged."""
    log = real_logs["task2_1"]
    est = stepped_task2_1[1]
    episodes = est.divergence_episodes()
    step_s = float(log.t_s[0] + 0.5 * log.duration_s)
    assert episodes and all(e.start_s > step_s for e in episodes), (episodes, step_s)


@needs_data
@pytest.mark.parametrize("stream", [False, True])
def test_run_reports_divergence_in_json_and_as_a_warning(stepped_task2_1, tmp_path, stream):
    """`run` (batch and --stream) lists the episodes in its JSON and warns once per episode."""
    import json

    from arenaloc.io.own import SIMULATED_LOG
    from arenaloc.io.simulink import write_plain_mat

    from .conftest import arenaloc

    from arenaloc.evaluation.metrics import position_error_m

    stepped, estimate = stepped_task2_1
    path = write_plain_mat(stepped, tmp_path / "stepped.mat", SIMULATED_LOG)
    proc = arenaloc("run", str(path), "--no-write", "--json", *(["--stream"] if stream else []))
    episodes = json.loads(proc.stdout)[0]["divergence"]
    assert episodes, proc.stdout
    # Each episode is a real one: its ToF readings disagree (chi2(1) median: 0.45), or, after a
    # relocalization from a memory the biased gyro corrupted, the filter is far off ground truth.
    err = position_error_m(estimate.X, stepped.ground_truth)
    for e in episodes:
        inside = (stepped.t_s >= e["start_s"]) & (stepped.t_s <= e["end_s"])
        assert e["median_tof_nis"] > 2.0 or np.nanmedian(err[inside]) > 0.1, (e, np.nanmedian(err[inside]))
    assert proc.stderr.count("filter diverging from") == len(episodes), proc.stderr


@pytest.mark.parametrize("scenario", slow_except(["circuit", "spin", "random"], "circuit"))
def test_no_covariance_repair_on_simulated_runs(scenario, healthy_runs):
    for seed in range(3):
        for init in ("gt", "blind"):
            assert healthy_runs(scenario, seed, init).covariance_repairs == 0, (scenario, seed, init)


@pytest.mark.parametrize("estimator", [Estimator, ReferenceEstimator])
def test_a_broken_covariance_is_repaired_and_reported(estimator):
    """P with a correlation above 1 (x, vx) and a held-fixed frame offset: repaired, reported, the fixed row kept."""
    config = default_config()
    est = estimator(config, 0.0, (0.0, -0.9, -1.5), initial_covariance(config, blind=True))
    est.diagnostics = []
    P = np.array(est.P)
    assert P[FRAME_YAW, FRAME_YAW] == 0.0  # a blind start holds the frame offset fixed
    P[X, VX] = P[VX, X] = 10.0 * np.sqrt(P[X, X] * P[VX, VX])
    est.P = P
    est.update_gyro(0.01, (0.0, 0.0, 0.0))
    events = est.health_events if estimator is Estimator else [d for d in est.diagnostics if d.kind == HEALTH]
    assert [e.reason for e in events] == [COVARIANCE_REPAIRED]
    assert events[0].z < 0  # the smallest eigenvalue it had
    assert np.linalg.eigvalsh(est.P).min() > -1e-12 * np.abs(est.P).max()
    assert np.all(est.P[FRAME_YAW] == 0.0) and np.all(est.P[:, FRAME_YAW] == 0.0)
    est.update_gyro(0.02, (0.0, 0.0, 0.0))  # sound now: no second repair
    events = est.health_events if estimator is Estimator else [d for d in est.diagnostics if d.kind == HEALTH]
    assert len(events) == (0 if estimator is Estimator else 1)


def test_a_non_finite_covariance_is_repaired():
    est = Estimator(default_config(), 0.0, (0.0, -0.9, -1.5))
    est.P[X, X] = np.inf
    est.P[X, VX] = est.P[VX, X] = np.nan
    est.update_gyro(0.01, (0.0, 0.0, 0.0))
    assert [e.reason for e in est.health_events] == [COVARIANCE_REPAIRED]
    assert np.isnan(est.health_events[0].z)
    assert np.all(np.isfinite(est.P)) and np.all(np.isfinite(est.x))


def test_the_repair_restores_a_covariance_and_keeps_fixed_states_fixed():
    """The one repair (both filters run it): sound, the fixed state still fixed, not singular, and
    as close to the original as raising its eigenvalues allows (the sound part unchanged)."""
    from arenaloc.estimator import kernels
    from arenaloc.estimator.common import REPAIR_EIGEN_FLOOR, repair_covariance

    rng = np.random.default_rng(4)
    for _ in range(20):
        A = rng.normal(size=(10, 10))
        P = A @ A.T
        P[3, 5] = P[5, 3] = 3 * np.sqrt(P[3, 3] * P[5, 5])  # a correlation of 3
        P[FRAME_YAW, :] = P[:, FRAME_YAW] = 0.0
        infinite = rng.random() < 0.3
        if infinite:
            P[1, 1] = np.inf
        repaired, smallest = repair_covariance(P.copy())
        assert np.isnan(smallest) if infinite else smallest == pytest.approx(np.linalg.eigvalsh(P).min(), rel=1e-9)
        assert kernels.covariance_is_sound(repaired)
        assert np.all(repaired[FRAME_YAW] == 0) and np.all(repaired[:, FRAME_YAW] == 0)  # the fixed state stays fixed
        keep = np.arange(10) != FRAME_YAW
        w = np.linalg.eigvalsh(repaired[np.ix_(keep, keep)])
        assert w.min() >= 0.99 * REPAIR_EIGEN_FLOOR * w.max() > 0  # not left singular
        if not infinite:
            # Only the negative eigen-directions moved: P minus the repair is negative semi-definite.
            assert np.linalg.eigvalsh(P - repaired).max() < 1e-9 * np.abs(P).max()
@needs_data
@pytest.mark.xfail(strict=True, reason="known miss (issue 19 item 9): the moving mean NIS hovers at 4-6 for 7 s, "
                   "above 6 for 0.1 s at most; a threshold of 5 flags it with no clean-log alarm (clean max 2.0) "
                   "but re-initialised the kidnapped still robot too early (16 deg off) under the earlier "
                   "still-only recovery; not re-measured with relocalization")
def test_a_wrong_start_that_fits_the_readings_half_the_time_is_reported(real_logs):
    """task1_1 started at 0,0,0 (1.24 m RMSE, 92 deg off): the wrong pose explains most ranges
    (median NIS 0.7), but the moving mean stays at 4-6 for about 7 s, against at most 2.1 on any
    clean log."""
    from arenaloc.estimator.start import Start

    config = default_config()
    est = localize(real_logs["task1_1"], config, Start.parse("0,0,0", config))
    assert est.divergence_episodes(), "a start 92 deg off went unflagged"


@pytest.mark.slow
def test_the_smoother_smooths_each_side_of_a_relocalization(asymmetric_tour):
    """A start 0.5 m and 60 degrees off in the L arena: the filter relocalizes; the smoother breaks its
    chain there and smooths the rest as well as the filter estimates it, or better."""
    from arenaloc.estimator.batch import run_estimator
    from arenaloc.estimator.smoother import smooth
    from arenaloc.evaluation.metrics import position_error_m

    config, log = asymmetric_tour
    x = np.zeros(10)
    x[X], x[Y], x[YAW] = pose_from_truth(log)
    kidnap_state(x, np.eye(10), (0.0, 0.0))
    start = np.array([x[X], x[Y], x[YAW]])
    est = run_estimator(log, config, start, blind=True)
    resets = est.diagnostics["t_s"][(est.diagnostics["kind"] == HEALTH) & (est.diagnostics["reason"] == REINITIALISED)]
    assert resets.size, [r.outcome for r in est.relocalizations]
    got = []
    smoothed, _ = smooth(log, config, start, blind=True, on_filtered=got.append)
    assert_same_estimate(got[0], est)  # its forward pass is the filter's run, relocalization and all
    assert np.all(np.isfinite(smoothed.X)) and np.all(np.isfinite(smoothed.P))
    after = log.t_s > est.row_time(resets[-1:])[0] + 2.0
    filtered_err = position_error_m(est.X, log.ground_truth)[after]
    smoothed_err = position_error_m(smoothed.X, log.ground_truth)[after]
    assert np.sqrt(np.mean(filtered_err**2)) < 0.03, np.sqrt(np.mean(filtered_err**2))
    assert np.sqrt(np.mean(smoothed_err**2)) <= np.sqrt(np.mean(filtered_err**2))


def test_run_json_lists_the_relocalizations(asymmetric_tour, tmp_path):
    """A diverging run's searches are in its --json (time on the row clock, outcome, hypotheses) and warned about."""
    from arenaloc.io.own import SIMULATED_LOG
    from arenaloc.io.simulink import write_plain_mat
    from arenaloc.pipeline import RunOptions, run_log

    config, log = asymmetric_tour
    x = np.zeros(10)
    x[X], x[Y], x[YAW] = pose_from_truth(log)
    kidnap_state(x, np.eye(10), (0.0, 0.0))
    from arenaloc.estimator.start import Start

    path = write_plain_mat(log, tmp_path / "l_tour.mat", SIMULATED_LOG)
    result = run_log(path, RunOptions(config, start=Start.pose(float(x[X]), float(x[Y]), float(x[YAW]))))
    searches = result.to_dict()["relocalizations"]
    assert searches and searches[-1]["outcome"] == "relocalized", searches
    assert all(log.t_s[0] <= r["t_s"] <= log.t_s[-1] and r["hypotheses"] for r in searches)
    assert any(w.startswith("relocalization at") for w in result.warnings), result.warnings


def test_a_rewind_past_a_relocalization_forgets_it(asymmetric_tour):
    """A live rewind (late reading) restores a snapshot taken before a search: replaying the
    reading that asked for it lists the search once, as the in-order run does."""
    config, log = asymmetric_tour
    events = events_from_log(log, config)
    clock = log.physical_time(log.t_s)
    est = Estimator(config, float(clock[0]), pose_from_truth(log), initial_covariance(config, blind=True))
    kicked, rewound = False, 0
    for j in range(len(events)):
        if not kicked and events.t_s[j] > 15.0:
            x, P = np.array(est.x), np.array(est.P)
            kidnap_state(x, P, (0.0, 0.0), 0.5, math.radians(60.0))
            est.x, est.P = x, P
            kicked = True
        before, snap = len(est.relocalizations), est.snapshot()
        apply_event(est, events, j)
        if len(est.relocalizations) > before:
            found = est.relocalizations[-1]
            est.restore(snap)
            assert len(est.relocalizations) == before
            apply_event(est, events, j)
            assert len(est.relocalizations) == before + 1
            assert est.relocalizations[-1].outcome == found.outcome
            rewound += 1
    assert rewound >= 1
