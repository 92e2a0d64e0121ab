"""Which directions of the position the rangefinders constrain, from the beam-wall geometry.

A range to a wall measures the distance along the wall's normal: its derivative with respect to
the position is ``h = -n / (n . u)`` for the wall normal ``n`` and beam direction ``u``
(:func:`arenaloc.arena.ray_casts`). Over a window of accepted readings ``i`` the position
information is the Fisher information of a linear-Gaussian measurement model,

    I = sum_i h_i h_i^T / sigma_i^2 ,

whose smallest eigenvalue ``lambda_min`` says how well the worst-determined direction (its
eigenvector) is known from the ranges alone: to ``1 / sqrt(lambda_min)`` [m] (the Cramer-Rao
bound). With every beam on walls of one axis (the robot square to a wall, standing or driving
along it) the other axis is not measured at all; the filter then carries it by dead reckoning
and its covariance should grow there. A stretch where ``1 / sqrt(lambda_min)`` exceeds
``min_std_m`` for at least ``min_duration_s`` is reported with the direction, the standard
deviation the filter claimed along it at the end, and (with ground truth) the largest error along
it, so that a reader can see whether the covariance was honest where the ranges said nothing.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from ..arena import Arena, ray_casts, sensor_walls
from ..config import EstimatorConfig
from ..estimator.state import TOF, X, Y, YAW
from ..log import GroundTruth

if TYPE_CHECKING:
    from ..estimator.batch import Estimate

#: Window over which readings are pooled [s]: the VL53L1X reports about four times a second.
WINDOW_S = 1.0
#: A direction the window's ranges determine to worse than this is unconstrained [m].
MIN_STD_M = 0.05
#: Shorter stretches are not reported [s].
MIN_DURATION_S = 1.0
#: Step of the scan [s].
STEP_S = 0.1


@dataclass(frozen=True)
class Unconstrained:
    """A stretch where the ranges left one direction of the position undetermined."""

    start_s: float
    end_s: float
    #: The undetermined direction in the estimate's frame, 0-180 [deg] (0: along x).
    direction_deg: float
    #: The best the window's ranges fixed that direction to, at its worst moment [m] (inf: not at all).
    ranges_std_m: float
    #: The filter's standard deviation along the direction at the stretch's end [m].
    reported_std_m: float
    #: The largest ground-truth error along the direction within the stretch [m] (NaN without truth).
    max_error_m: float

    def to_dict(self) -> dict:
        """JSON-ready (an infinite ``ranges_std_m`` as None)."""
        return {"start_s": self.start_s, "end_s": self.end_s, "direction_deg": self.direction_deg,
                "ranges_std_m": self.ranges_std_m if math.isfinite(self.ranges_std_m) else None,
                "reported_std_m": self.reported_std_m,
                "max_error_m": self.max_error_m if math.isfinite(self.max_error_m) else None}


def position_information(est: Estimate, config: EstimatorConfig) -> tuple[np.ndarray, np.ndarray]:
    """Times (filter clock) and ``(h_x^2, h_x h_y, h_y^2) / sigma^2`` (N, 3) of every accepted ToF update,
    from the estimated pose at each reading (see the module docstring)."""
    d = est.diagnostics
    if not d or "kind" not in d:
        return np.zeros(0), np.zeros((0, 3))
    acc = (d["kind"] == TOF) & (d["reason"] == 0)
    t, sensor = d["t_s"][acc], d["sensor"][acc].astype(int)
    walls = Arena.from_config(config.arena).walls
    seen = sensor_walls(walls, config.arena, config.tof.sensors)
    x = np.interp(t, est.clock_s, est.X[:, X])
    y = np.interp(t, est.clock_s, est.X[:, Y])
    psi = np.interp(t, est.clock_s, np.unwrap(est.X[:, YAW] + est.frame_yaw_rad))
    out = np.zeros((t.size, 3))
    for i, spec in enumerate(config.tof.sensors):
        m = sensor == i
        if not m.any():
            continue
        c, s = np.cos(psi[m]), np.sin(psi[m])
        hits = ray_casts(seen[i], x[m] + c * spec.lever_x_m - s * spec.lever_y_m,
                         y[m] + s * spec.lever_x_m + c * spec.lever_y_m, psi[m] + math.radians(spec.angle_deg))
        h = np.where(np.isfinite(hits.range_m)[:, None], hits.d_range_d_xy, 0.0)
        noise = min([st.noise_m for st in spec.status] or [spec.noise_m])
        out[m] = np.column_stack([h[:, 0] ** 2, h[:, 0] * h[:, 1], h[:, 1] ** 2]) / noise**2
    return t, out


def _weakest(info: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Smallest eigenvalue and its eigenvector's angle [rad] of 2x2 symmetric ``(a, b, c)`` rows."""
    a, b, c = info[:, 0], info[:, 1], info[:, 2]
    half_trace, half_diff = (a + c) / 2, (a - c) / 2
    radius = np.hypot(half_diff, b)
    # The eigenvector of the smaller eigenvalue is perpendicular to the principal axis at
    # 0.5 atan2(2b, a - c).
    return half_trace - radius, 0.5 * np.arctan2(2 * b, a - c) + math.pi / 2


def unconstrained_stretches(est: Estimate, config: EstimatorConfig, truth: GroundTruth | None = None,
                            window_s: float = WINDOW_S, min_std_m: float = MIN_STD_M,
                            min_duration_s: float = MIN_DURATION_S) -> list[Unconstrained]:
    """The stretches of ``est`` where the ranges of the last ``window_s`` left a direction of
    the position known to worse than ``min_std_m`` for at least ``min_duration_s`` (times on
    the log's row time)."""
    if est.clock_s.size < 2:
        return []
    t, rows = position_information(est, config)
    cum = np.vstack([np.zeros((1, 3)), np.cumsum(rows, axis=0)])
    grid = np.arange(est.clock_s[0] + window_s, est.clock_s[-1], STEP_S)
    if grid.size == 0:
        return []
    hi = np.searchsorted(t, grid, side="right")
    lo = np.searchsorted(t, grid - window_s, side="right")
    lam, angle = _weakest(cum[hi] - cum[lo])
    weak = lam < 1.0 / min_std_m**2
    out = []
    edges = np.flatnonzero(np.diff(np.r_[0, weak.astype(int), 0]))
    for a, b in zip(edges[::2], edges[1::2]):
        # The stretch starts when the window's readings stopped fixing the direction: window_s before the first weak step.
        t0, t1 = grid[a] - window_s, grid[b - 1]
        if t1 - t0 < min_duration_s:
            continue
        worst = a + int(np.argmin(lam[a:b]))
        direction = float(np.mod(np.mean(np.unwrap(2 * angle[a:b])) / 2, math.pi))
        v = np.array([math.cos(direction), math.sin(direction)])
        r0, r1 = np.searchsorted(est.clock_s, [t0, t1])
        r1 = min(int(r1), est.clock_s.size - 1)
        reported = math.nan
        if est.P is not None:
            P = est.P[r1]
            Pxy = P[np.ix_([X, Y], [X, Y])] if P.ndim == 2 else np.diag(P[[X, Y]])
            reported = float(math.sqrt(max(v @ Pxy @ v, 0.0)))
        max_error = math.nan
        if truth is not None:
            err = est.X[r0:r1 + 1][:, [X, Y]] - truth.position_m[r0:r1 + 1, :2]
            along = np.abs(err @ v)
            if np.isfinite(along).any():
                max_error = float(np.nanmax(along))
        # Below 1 m^-2 the direction is not measured at all (a numerical zero, not a figure).
        ranges_std = 1.0 / math.sqrt(lam[worst]) if lam[worst] > 1.0 else math.inf
        row_t = est.row_time(np.array([t0, t1]))
        out.append(Unconstrained(float(row_t[0]), float(row_t[1]), math.degrees(direction), ranges_std, reported,
                                 max_error))
    return out
