"""The tuning objective: one number from the per-log accuracy of a configuration (lower is better).

    objective = mean(position RMSE) + 0.5 * max(position RMSE) + 0.005 m/deg * mean(yaw RMSE)

over all logs of the study at once, in metres. The worst-log term keeps a setting from buying a
better average with one log much worse; the yaw term (0.3 deg of yaw RMSE weighs 1.5 mm) breaks
ties between settings of equal position accuracy. A configuration fails when any log's result
is not finite or any log's position RMSE exceeds 1 m (the filter lost the robot): such a trial
is pruned, whatever the other logs give.

Optionally (``robust_weight > 0``, ``arenaloc tune --robust W``) each log is also run with half of
its ToF readings dropped, and ``W * mean(position RMSE of those runs)`` is added: settings that
trust the accelerometer or the gate too much show there first.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

#: Weight of the worst log's position RMSE.
WORST_WEIGHT = 0.5
#: Weight of the mean yaw RMSE [m/deg].
YAW_WEIGHT_M_PER_DEG = 0.005
#: A log whose position RMSE exceeds this fails the trial [m].
FAIL_RMSE_M = 1.0
#: The fault of the robustness term (see :mod:`arenaloc.tuning.work`).
ROBUST_FAULT = "drop_tof"
#: One line describing the objective (study metadata, the tuned file's header, reports).
DESCRIPTION = (f"mean position RMSE + {WORST_WEIGHT:g} * worst position RMSE + {YAW_WEIGHT_M_PER_DEG:g} m/deg"
               f" * mean yaw RMSE [m]; a non-finite result or a log over {FAIL_RMSE_M:g} m fails")


def describe(robust_weight: float = 0.0) -> str:
    """:data:`DESCRIPTION`, with the robustness term when it is on."""
    if not robust_weight:
        return DESCRIPTION
    return DESCRIPTION + (f"; + {robust_weight:g} * mean position RMSE with half the ToF readings dropped")


@dataclass(frozen=True)
class LogScore:
    """One log's result under one configuration."""

    log: str
    position_rmse_m: float
    yaw_rmse_deg: float
    max_position_error_m: float = float("nan")
    runtime_s: float = 0.0
    error: str | None = None

    def to_dict(self) -> dict:
        """Plain dict."""
        return {"log": self.log, "position_rmse_m": self.position_rmse_m, "yaw_rmse_deg": self.yaw_rmse_deg,
                "max_position_error_m": self.max_position_error_m, "runtime_s": self.runtime_s,
                "error": self.error}


def failure(score: LogScore) -> str | None:
    """Why this log's result fails the trial, or None."""
    if score.error:
        return f"{score.log}: {score.error}"
    if not (math.isfinite(score.position_rmse_m) and math.isfinite(score.yaw_rmse_deg)):
        return f"{score.log}: non-finite result"
    if score.position_rmse_m > FAIL_RMSE_M:
        return f"{score.log}: position RMSE {score.position_rmse_m:.3g} m > {FAIL_RMSE_M:g} m"
    return None


def robust_failure(score: LogScore) -> str | None:
    """Why a faulted run fails the trial (not finite, or the filter raised), or None."""
    if score.error:
        return f"{score.log}: {score.error}"
    if not math.isfinite(score.position_rmse_m):
        return f"{score.log}: non-finite result"
    return None


def objective_value(position_rmse_m: Sequence[float], yaw_rmse_deg: Sequence[float],
                    robust_position_rmse_m: Sequence[float] = (), robust_weight: float = 0.0) -> float:
    """The objective of per-log position RMSEs [m] and yaw RMSEs [deg] (NaN if any is not finite),
    plus ``robust_weight`` times the mean of the faulted runs' position RMSEs when given."""
    if len(position_rmse_m) == 0 or len(position_rmse_m) != len(yaw_rmse_deg):
        raise ValueError("objective needs one position and one yaw RMSE per log, at least one log")
    values = list(position_rmse_m) + list(yaw_rmse_deg) + list(robust_position_rmse_m)
    if not all(math.isfinite(v) for v in values):
        return float("nan")
    n = len(position_rmse_m)
    out = (sum(position_rmse_m) / n + WORST_WEIGHT * max(position_rmse_m)
           + YAW_WEIGHT_M_PER_DEG * sum(yaw_rmse_deg) / n)
    if robust_weight and len(robust_position_rmse_m):
        out += robust_weight * sum(robust_position_rmse_m) / len(robust_position_rmse_m)
    return out


def score(scores: Sequence[LogScore], robust: Sequence[LogScore] = (), robust_weight: float = 0.0) -> float:
    """The objective of a sequence of :class:`LogScore` (NaN if any fails), with the faulted runs'."""
    if any(failure(s) for s in scores) or any(robust_failure(s) for s in robust):
        return float("nan")
    return objective_value([s.position_rmse_m for s in scores], [s.yaw_rmse_deg for s in scores],
                           [s.position_rmse_m for s in robust], robust_weight)
