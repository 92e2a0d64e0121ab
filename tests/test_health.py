"""Filter health: the divergence detector reports, and re-initialisation while still recovers."""

from __future__ import annotations

import numpy as np
import pytest

from arenaloc.config import EstimatorConfig, default_config
from arenaloc.estimator.batch import apply_event, events_from_log, localize
from arenaloc.estimator.common import initial_covariance
from arenaloc.estimator.filter import Estimator
from arenaloc.estimator.health import DivergenceEpisode, divergence_episodes
from arenaloc.estimator.init import pose_from_truth
from arenaloc.estimator.reference import ReferenceEstimator
from arenaloc.estimator.state import CONVERGED, DIVERGING, HEALTH, REINITIALISED, TOF
from arenaloc.faults import gyro_bias_step, spurious_tof
from arenaloc.simulation import simulate

from .conftest import TASK_LOGS, needs_data


def _with_reinit(config: EstimatorConfig, on: bool = True) -> EstimatorConfig:
    return config.model_copy(update={"health": config.health.model_copy(update={"reinit_when_still": on})})


def _kidnapped_run(config: EstimatorConfig, kick_yaw_deg: float, kick_m: float = 0.0, kick_at_s: float = 5.0,
                   estimator: type = Estimator):
    """A simulated robot standing still; at ``kick_at_s`` the filter's heading (and position) is knocked off.

    Returns the health events ``(t_s, reason)``, the final position and heading errors, and the
    final state.
    """
    log = simulate("still", seed=0, duration_s=20.0)
    events = events_from_log(log, config)
    clock = log.physical_time(log.t_s)
    # A blind start: the sensors' frame is the frame, so the heading has no second state to hide in.
    est = estimator(config, float(clock[0]), pose_from_truth(log), initial_covariance(config, blind=True))
    est.diagnostics = []  # the reference filter keeps its diagnostics only when given a list
    health, kicked = [], False
    for j in range(len(events)):
        apply_event(est, events, j)
        if not kicked and events.t_s[j] > kick_at_s:
            est.x[6] += np.radians(kick_yaw_deg)
            est.x[0] += kick_m
            kicked = True
        last_health = getattr(est, "last_health", None)
        if last_health is not None:
            health.append((float(events.t_s[j]), last_health.reason))
    if isinstance(est, ReferenceEstimator):
        health = [(d.t_s, d.reason) for d in est.diagnostics if d.kind == HEALTH]
    x, _ = est.state_at(float(clock[-1]))
    gt = log.ground_truth
    pos_err = float(np.hypot(x[0] - gt.position_m[-1, 0], x[3] - gt.position_m[-1, 1]))
    yaw_err = float(np.degrees(abs(np.angle(np.exp(1j * (x[6] - gt.yaw_rad()[-1]))))))
    return health, pos_err, yaw_err, x


def test_a_knocked_off_heading_is_reported_and_stays_lost_without_recovery():
    health, pos_err, yaw_err, _ = _kidnapped_run(_with_reinit(default_config(), False), 30.0)
    assert [r for _, r in health] == [DIVERGING]
    assert 5.0 < health[0][0] < 5.0 + 3.0  # within sustain_s (1 s) and the mean's rise
    assert pos_err > 0.1 or yaw_err > 10.0, (pos_err, yaw_err)  # what recovery is for


def test_recovery_reinitialises_from_the_tof_readings_while_still():
    health, pos_err, yaw_err, _ = _kidnapped_run(_with_reinit(default_config()), 30.0, kick_m=0.25)
    assert REINITIALISED in [r for _, r in health], health
    # Heading back within the blind-start uncertainty (5 deg): beams meeting the walls square fix it
    # only to second order while the robot stands still.
    assert pos_err <= 0.02 and yaw_err <= 5.0, (pos_err, yaw_err)


def test_no_alarm_and_no_reinitialisation_on_a_healthy_run():
    log = simulate("circuit", seed=0)
    est = localize(log, _with_reinit(default_config()), "gt")
    assert not np.any(est.diagnostics["kind"] == HEALTH)


def test_divergence_episodes_pair_events():
    d = {"t_s": np.array([1.0, 2.0, 3.0, 4.0, 5.0, 6.0]), "kind": np.array([TOF, HEALTH, HEALTH, HEALTH, HEALTH, TOF]),
         "reason": np.array([0, DIVERGING, CONVERGED, DIVERGING, REINITIALISED, 0]),
         "z": np.array([0.1, 7.0, 2.0, 9.0, 8.0, 0.3])}
    assert divergence_episodes(d) == [DivergenceEpisode(2.0, 3.0, 7.0, "converged"),
                                      DivergenceEpisode(4.0, 5.0, 9.0, "re-initialised")]
    d["reason"][4] = 0
    d["kind"][4] = TOF
    assert divergence_episodes(d, end_s=6.5) == [DivergenceEpisode(2.0, 3.0, 7.0, "converged"),
                                                 DivergenceEpisode(4.0, 6.5, 9.0, "end of run")]


@needs_data
@pytest.mark.parametrize("name", TASK_LOGS)
def test_no_false_alarm_on_real_logs_clean_or_with_spurious_ranges(real_logs, name):
    config = default_config()
    for log in (real_logs[name], spurious_tof(real_logs[name])):
        est = localize(log, config)
        assert divergence_episodes(est.diagnostics) == [], log.name


@needs_data
def test_a_gyro_step_too_big_to_track_is_reported(real_logs):
    """+0.1 rad/s halfway through task2_1 (5.7 deg/s: far beyond the bias random walk) loses the filter: flagged."""
    log = real_logs["task2_1"]
    est = localize(gyro_bias_step(log, step_radps=0.1), default_config())
    episodes = divergence_episodes(est.diagnostics, est.row_time(est.diagnostics["t_s"]), float(log.t_s[-1]))
    step_s = float(log.t_s[0] + 0.5 * log.duration_s)
    assert episodes and all(e.start_s > step_s for e in episodes), (episodes, step_s)


def test_compiled_and_reference_agree_through_a_reinitialisation():
    config = _with_reinit(default_config())
    fast = _kidnapped_run(config, 30.0, kick_m=0.25)
    slow = _kidnapped_run(config, 30.0, kick_m=0.25, estimator=ReferenceEstimator)
    # The streaming filter shows the last health event of each reading (diverging and
    # re-initialised can come with the same one); the reference lists them all.
    assert [r for _, r in fast[0]] == [REINITIALISED] and [r for _, r in slow[0]] == [DIVERGING, REINITIALISED]
    assert fast[0][0][0] == pytest.approx(slow[0][1][0])
    np.testing.assert_allclose(fast[3], slow[3], rtol=0, atol=1e-7)
