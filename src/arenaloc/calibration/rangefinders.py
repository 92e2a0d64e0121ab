"""Rangefinders as they really read: the arena as the beams see it, each sensor's response, and
each range-status code's noise, fitted from a robot's own logs against its ground truth.

Model of one reading of sensor ``s`` with status ``c``, taken ``latency`` before its logged time::

    psi     = yaw_gt(t - latency) + offset[log]           sensors' heading
    origin  = p_gt(t - latency) + R(psi) lever[s]
    d       = distance along psi + angle[s] from origin to the arena's walls
    reading = scale[s] d + bias[s] + e,   e ~ N(0, noise[s, c]^2 + (k[s] tan(incidence))^2)

The arena is a rectangle of half sizes ``hx, hy`` centred at ``(cx, cy)`` and rotated by ``phi``
in the ground-truth frame: a motion-capture frame is set up by hand, and the walls the beams
meet are neither where the nominal map puts them nor square to that frame (the measured logs'
walls sit rotated by about -4 degrees). ``offset[log]`` is the heading of the sensors against
the motion-capture rigid body, which changes between sessions; one sensor's angle is held at its
nominal value, since the offsets absorb any common rotation.

The fit is :func:`scipy.optimize.least_squares` with a soft-L1 loss inside physical bounds, its
start from a grid search of each log's offset; the latency is the one of a grid whose fit has
the least robust cost. Status codes are judged on the residuals of the fitted model: a code whose
readings spread more than :data:`MAX_CODE_NOISE_M` (square on to a wall) carries no range
information and is not used; one with too few readings to judge is kept, weighted as the
sensor's noisiest code (refusing it would blind the filter wherever the sensor reports it). A reading's
noise in the profile is its code's robust spread, inflated for the correlation of successive
errors (a second of correlated error does not average away: the variance of a mean of ``n``
readings with lag-one correlation ``rho`` is ``(1 + rho) / (1 - rho)`` times that of independent
ones), the factor capped at :data:`MAX_CORRELATION_INFLATION`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np

from ..log import SensorLog
from .common import Estimate, join_sources, truth

#: Soft-L1 loss scale of the fit [m]: beams through wall holes or onto the robot's own parts do not pull it.
LOSS_SCALE_M = 0.03
#: Latencies tried [s]: the VL53L1X integrates for tens of ms and its readings reach the log late.
LATENCY_GRID_S = (0.0, 0.05, 0.1, 0.15, 0.2, 0.25, 0.3)
#: Fewer readings of a log than this: its own latency is not judged (for the spread between logs).
MIN_LOG_READINGS = 50
#: A log whose residuals' spread changes by less than this fraction over the latency grid says
#: nothing of its latency (a straight run whose beams point across its motion, a stand): not judged.
MIN_LATENCY_CONTRAST = 0.02
#: A status code whose readings spread more than this square on is not used [m].
MAX_CODE_NOISE_M = 0.25
#: Residuals within this are inliers for the correlation and incidence estimates [m].
INLIER_M = 0.1
#: Fewer readings of a code than this square on: its noise is not judged (the code is kept with
#: the sensor's widest kept noise).
MIN_CODE_READINGS = 20
#: Noise of a rarely seen code of a sensor none of whose codes could be judged [m].
RARE_CODE_NOISE_M = 0.05
#: Readings meeting their wall within this many degrees of square on give the noise of their code.
SQUARE_ON_DEG = 25.0
#: Cap of the factor the noise is inflated by for correlated errors (a choice, held by
#: leave-one-out runs over the measured logs; see the docs' benchmarks page).
MAX_CORRELATION_INFLATION = 2.0
#: Residuals beyond this many noise sigmas: a Gaussian gives 6e-5 of them.
TAIL_SIGMAS = 4.0
#: A larger share of used readings beyond :data:`TAIL_SIGMAS` makes the range errors heavy-tailed.
HEAVY_TAIL_FRACTION = 0.01
#: Profile gating for heavy-tailed ranges: Huber weight above this normalised innovation, and a
#: wider gate (the Huber weight bounds each reading's pull, so the gate need not do it).
HEAVY_TAIL_HUBER_K = 1.5
HEAVY_TAIL_CHI2_GATE = 25.0
#: Noise floor [m]: whole-millimetre readings.
MIN_NOISE_M = 0.003
#: Bounds of the fit: arena rotation [rad], centre [m], half size [m] around the nominal, mounting lever [m], bias [m], scale.
#: angle [rad] around nominal, lever [m], bias [m], scale, a wall a sensor sees displaced [m].
BOUNDS = {"phi": 0.2, "centre": 0.3, "half": 0.25, "angle": 0.35, "lever": 0.2, "bias": 0.3, "scale": 0.2,
          "wall": 0.5}
#: A sensor whose median residual on one wall exceeds this sees that wall displaced [m]: the fit
#: then gives it an offset of its own for that wall.
DISPLACED_WALL_M = 0.05
#: Weight of the prior that holds each wall offset near zero, in readings (see :func:`fit`): a
#: light hold that only settles an offset the readings leave undetermined (a wall that sensor
#: alone sees), not one they measure (the pairs fitted are those whose residuals show them).
WALL_PRIOR_READINGS = 2.0


#: The rectangle's walls in the arena's frame, in the order of :func:`cast`'s wall index.
WALLS = ("+x", "-x", "+y", "-y")
#: Each of :data:`WALLS` as a side of :meth:`RangefinderCalibration.outline` (side k runs from
#: corner k to corner k + 1: +y, -x, -y, +x).
OUTLINE_SIDE = (3, 1, 0, 2)


#: Readings (within :data:`INLIER_M` of the fit) a sensor needs on walls of each axis for its
#: mounting to be determined: a sensor that saw walls of one axis only (one straight drive) gives
#: its lever arm along the other no constraint, whatever the fit's formal errors say.
MIN_AXIS_READINGS = 50


@dataclass(frozen=True, eq=False)
class Readings:
    """Every new ToF reading with a positive range at a valid ground-truth row, with the ground
    truth's pose at its time (shifted by :meth:`at_latency`)."""

    log_names: tuple[str, ...]
    log: np.ndarray
    sensor: np.ndarray
    range_m: np.ndarray
    status: np.ndarray
    t_s: np.ndarray
    x: np.ndarray
    y: np.ndarray
    yaw: np.ndarray


def collect(logs: list[SensorLog], streams: tuple[str, ...], latency_s: float = 0.0,
            refused: frozenset[tuple[int, int]] = frozenset()) -> Readings:
    """The readings of ``streams`` in ``logs`` (ground truth taken ``latency_s`` before each), without
    those of each ``(sensor, status code)`` of ``refused``."""
    cols: dict[str, list[np.ndarray]] = {k: [] for k in ("log", "sensor", "range", "status", "t", "x", "y", "yaw")}
    names: list[str] = []
    for log in logs:
        tr = truth(log)
        if tr is None:
            continue
        got = False
        for si, name in enumerate(streams):
            s = log.stream(name)
            if s is None or s.values.shape[1] < 1:
                continue
            rows = np.flatnonzero(s.is_reading)
            v = s.values[rows]
            status = v[:, 3] if v.shape[1] >= 4 else np.zeros(rows.size)
            ok = tr.valid[rows] & np.isfinite(v[:, 0]) & (v[:, 0] > 0.0) & np.isfinite(status)
            if not ok.any():
                continue
            got = True
            t = tr.t_phys[rows[ok]]
            x, y, yaw = tr.at(t - latency_s)
            for key, value in (("log", np.full(ok.sum(), len(names))), ("sensor", np.full(ok.sum(), si)),
                               ("range", v[ok, 0]), ("status", status[ok]), ("t", t), ("x", x), ("y", y),
                               ("yaw", yaw)):
                cols[key].append(value)
        if got:
            names.append(log.name)
    if not names:
        raise ValueError("no log has ToF readings with valid ground truth")
    c = {k: np.concatenate(v) for k, v in cols.items()}
    if refused:
        keep = ~np.array([(int(si), int(code)) in refused for si, code in zip(c["sensor"], c["status"])], dtype=bool)
        c = {k: v[keep] for k, v in c.items()}
    return Readings(tuple(names), c["log"].astype(int), c["sensor"].astype(int), c["range"], c["status"], c["t"],
                    c["x"], c["y"], c["yaw"])


@dataclass(frozen=True)
class Layout:
    """Where each figure sits in the fit's parameter vector: the arena (5), each log's heading
    offset, each sensor's 5 (angle, lever x, lever y, bias, scale), then one offset per
    ``(sensor, wall)`` of ``displaced``: a wall that sensor sees moved towards the robot."""

    n_logs: int
    n_sensors: int
    displaced: tuple[tuple[int, int], ...] = ()

    @property
    def size(self) -> int:
        """Number of parameters."""
        return 5 + self.n_logs + 5 * self.n_sensors + len(self.displaced)

    def sensor(self, p: np.ndarray) -> np.ndarray:
        """Per sensor: angle offset from nominal [rad], lever x, lever y [m], bias [m], scale."""
        start = 5 + self.n_logs
        return p[start:start + 5 * self.n_sensors].reshape(self.n_sensors, 5)

    def offsets(self, p: np.ndarray) -> np.ndarray:
        """Per log: heading offset of the sensors against the ground truth [rad]."""
        return p[5:5 + self.n_logs]

    def wall_offsets(self, p: np.ndarray) -> np.ndarray:
        """(sensors, 4): how far each sensor sees each wall moved towards the robot [m]."""
        out = np.zeros((self.n_sensors, 4))
        start = 5 + self.n_logs + 5 * self.n_sensors
        for k, (s, w) in enumerate(self.displaced):
            out[s, w] = p[start + k]
        return out


def cast(p: np.ndarray, lay: Layout, d: Readings, nominal_rad: np.ndarray) -> tuple[np.ndarray, ...]:
    """Predicted reading, wall index (0 +x, 1 -x, 2 +y, 3 -y in the arena's frame) and cosine of
    incidence of every reading for parameters ``p``."""
    phi, cx, cy, hx, hy = p[:5]
    sp = lay.sensor(p)
    s = d.sensor
    psi = d.yaw + lay.offsets(p)[d.log]
    c, sn = np.cos(psi), np.sin(psi)
    ox = d.x + c * sp[s, 1] - sn * sp[s, 2] - cx
    oy = d.y + sn * sp[s, 1] + c * sp[s, 2] - cy
    cp, sp_ = math.cos(phi), math.sin(phi)
    ax, ay = cp * ox + sp_ * oy, -sp_ * ox + cp * oy  # the beam origin in the arena's frame
    th = psi + nominal_rad[s] + sp[s, 0] - phi
    ux, uy = np.cos(th), np.sin(th)
    with np.errstate(divide="ignore", invalid="ignore"):
        tx = np.where(ux > 0, (hx - ax) / ux, (-hx - ax) / ux)
        ty = np.where(uy > 0, (hy - ay) / uy, (-hy - ay) / uy)
    on_x = tx < ty
    dist = np.where(on_x, tx, ty)
    wall = np.where(on_x, np.where(ux > 0, 0, 1), np.where(uy > 0, 2, 3))
    cos_inc = np.where(on_x, np.abs(ux), np.abs(uy))
    if lay.displaced:
        # A wall moved towards the robot by delta shortens the beam by delta / cos(incidence).
        dist = dist - lay.wall_offsets(p)[s, wall] / np.maximum(cos_inc, 1e-3)
    return sp[s, 4] * dist + sp[s, 3], wall, cos_inc


def _soft_l1(r: np.ndarray) -> float:
    r = np.where(np.isfinite(r), r, 1.0)
    return float(np.sum(np.sqrt(1.0 + (r / LOSS_SCALE_M) ** 2) - 1.0))


def _start(d: Readings, lay: Layout, nominal_rad: np.ndarray, centre_m: tuple[float, float],
           half_m: tuple[float, float]) -> np.ndarray:
    """Nominal geometry with each log's offset from a 1-degree grid search."""
    p = np.r_[0.0, centre_m[0], centre_m[1], half_m[0], half_m[1], np.zeros(lay.n_logs),
              np.tile([0.0, 0.0, 0.0, 0.0, 1.0], lay.n_sensors), np.zeros(len(lay.displaced))]
    grid = np.radians(np.arange(-180.0, 180.0, 1.0))
    one = Layout(1, lay.n_sensors, lay.displaced)
    for li in range(lay.n_logs):
        m = d.log == li
        sub = Readings(d.log_names, np.zeros(m.sum(), int), d.sensor[m], d.range_m[m], d.status[m], d.t_s[m],
                       d.x[m], d.y[m], d.yaw[m])
        costs = [_soft_l1(sub.range_m - cast(np.r_[p[:5], off, p[5 + lay.n_logs:]], one, sub, nominal_rad)[0])
                 for off in grid]
        p[5 + li] = grid[int(np.argmin(costs))]
    return p


def _bounds(p0: np.ndarray, lay: Layout, reference: int) -> tuple[np.ndarray, np.ndarray]:
    b = BOUNDS
    cx, cy, hx, hy = p0[1:5]
    lo = np.r_[-b["phi"], cx - b["centre"], cy - b["centre"], hx - b["half"], hy - b["half"],
               lay.offsets(p0) - math.radians(20.0),
               np.tile([-b["angle"], -b["lever"], -b["lever"], -b["bias"], 1.0 - b["scale"]], lay.n_sensors),
               np.full(len(lay.displaced), -b["wall"])]
    hi = np.r_[b["phi"], cx + b["centre"], cy + b["centre"], hx + b["half"], hy + b["half"],
               lay.offsets(p0) + math.radians(20.0),
               np.tile([b["angle"], b["lever"], b["lever"], b["bias"], 1.0 + b["scale"]], lay.n_sensors),
               np.full(len(lay.displaced), b["wall"])]
    k = 5 + lay.n_logs + 5 * reference  # the reference sensor's angle is held
    lo[k], hi[k] = -1e-12, 1e-12
    return lo, hi


@dataclass(frozen=True, eq=False)
class Fit:
    """One least-squares fit at one latency."""

    latency_s: float
    p: np.ndarray
    covariance: np.ndarray
    at_bound: np.ndarray
    readings: Readings
    cost: float
    layout: Layout


def fit(logs: list[SensorLog], streams: tuple[str, ...], nominal_deg: tuple[float, ...],
        centre_m: tuple[float, float], half_m: tuple[float, float], latency_s: float, reference: int = 0,
        displaced: tuple[tuple[int, int], ...] = (), refused: frozenset[tuple[int, int]] = frozenset()) -> Fit:
    """Fit the model of the module docstring to ``logs`` at one latency, with an offset of its
    own for each ``(sensor, wall)`` of ``displaced``, leaving out the readings of each
    ``(sensor, status code)`` of ``refused``."""
    from scipy.optimize import least_squares

    d = collect(logs, streams, latency_s, refused)
    lay = Layout(len(d.log_names), len(streams), displaced)
    nominal = np.radians(np.asarray(nominal_deg, float))
    p0 = _start(d, lay, nominal, centre_m, half_m)
    lo, hi = _bounds(p0, lay, reference)
    p0 = np.clip(p0, lo, hi)

    walls_at = 5 + lay.n_logs + 5 * lay.n_sensors

    def residuals(p: np.ndarray) -> np.ndarray:
        r = d.range_m - cast(p, lay, d, nominal)[0]
        # A wall offset costs as much as WALL_PRIOR_READINGS readings that far off.
        return np.r_[np.where(np.isfinite(r), r, 1.0), WALL_PRIOR_READINGS * p[walls_at:]]

    res = least_squares(residuals, p0, bounds=(lo, hi), loss="soft_l1", f_scale=LOSS_SCALE_M, x_scale="jac")
    r = res.fun[:d.range_m.size]
    inl = np.abs(res.fun) < 2.0 * LOSS_SCALE_M
    inl[d.range_m.size:] = True
    free = ~res.active_mask.astype(bool)
    free[5 + lay.n_logs + 5 * reference] = False
    cov = np.full((lay.size, lay.size), np.nan)
    J = res.jac[inl][:, free]
    dof = max(1, int(inl.sum()) - int(free.sum()))
    try:
        cov[np.ix_(free, free)] = np.linalg.inv(J.T @ J) * float(np.sum(r[inl[:r.size]] ** 2) / dof)
    except np.linalg.LinAlgError:
        pass
    at_bound = res.active_mask != 0
    at_bound[5 + lay.n_logs + 5 * reference] = False
    return Fit(latency_s, res.x, cov, at_bound, d, _soft_l1(r), lay)


def log_latencies(fit_: Fit, readings: list[Readings], nominal_rad: np.ndarray) -> np.ndarray:
    """Each log's own best latency [s] with the fit's other figures held: the latency of
    :data:`LATENCY_GRID_S` at which that log's residuals (of ``readings``, the fits' own at each
    latency of the grid) spread least (1.4826 MAD), refined by the parabola through it and its neighbours (at an end of
    the grid, that end: 0 is a bound of any latency). NaN for a log of fewer than
    :data:`MIN_LOG_READINGS` readings or whose spread changes by less than
    :data:`MIN_LATENCY_CONTRAST` over the grid."""
    spread = []
    for d in readings:
        pred, _, _ = cast(fit_.p, fit_.layout, d, nominal_rad)
        r = d.range_m - pred
        spread.append([robust_std(r[(d.log == li) & np.isfinite(r)]) if ((d.log == li) & np.isfinite(r)).sum()
                       >= MIN_LOG_READINGS else math.nan for li in range(len(d.log_names))])
    spread = np.array(spread)  # (latencies, logs)
    step = LATENCY_GRID_S[1] - LATENCY_GRID_S[0]
    out = np.full(spread.shape[1], math.nan)
    for li in range(spread.shape[1]):
        s = spread[:, li]
        if not np.all(np.isfinite(s)) or s.max() < (1.0 + MIN_LATENCY_CONTRAST) * s.min():
            continue
        k = int(np.argmin(s))
        out[li] = LATENCY_GRID_S[k]
        if 0 < k < s.size - 1:
            curvature = s[k - 1] - 2.0 * s[k] + s[k + 1]
            out[li] += step * 0.5 * (s[k - 1] - s[k + 1]) / curvature if curvature > 0 else 0.0
    return out


def latency_spread(latencies_s: np.ndarray, latency_s: float, source: str) -> Estimate | None:
    """How much a run's ToF latency differs from the one the profile gives every run (``latency_s``):
    the RMS of the logs' own latencies (:func:`log_latencies`) about it, with its standard error
    ``s / sqrt(2 n)`` (normal samples); None with fewer than two logs judged. Each log's own
    estimation error is in it too, so it errs large."""
    v = latencies_s[np.isfinite(latencies_s)]
    if v.size < 2:
        return None
    s = float(np.sqrt(np.mean((v - latency_s) ** 2)))
    return Estimate(s, s / math.sqrt(2.0 * v.size), int(v.size), source, unit="s",
                    method="RMS about the profile's latency of each log's best ToF latency, the fit's other figures held")


def robust_std(x: np.ndarray) -> float:
    """Standard deviation from the median absolute deviation (1.4826 MAD)."""
    return float(1.4826 * np.median(np.abs(x - np.median(x)))) if x.size else math.nan


def lag_one_correlation(t_s: np.ndarray, r: np.ndarray, max_gap_s: float = 0.5) -> float:
    """Correlation of successive residuals of one sensor (pairs at most ``max_gap_s`` apart)."""
    order = np.argsort(t_s, kind="stable")
    t, x = t_s[order], r[order]
    pair = np.diff(t) <= max_gap_s
    a, b = x[:-1][pair], x[1:][pair]
    keep = (np.abs(a) < INLIER_M) & (np.abs(b) < INLIER_M)
    if keep.sum() < 10:
        return 0.0
    return float(np.corrcoef(a[keep], b[keep])[0, 1])


@dataclass(frozen=True)
class CodeNoise:
    """One status code of one sensor: its readings' spread square on, and whether it is used."""

    code: int
    n: int
    noise_m: Estimate
    used: bool
    why: str


@dataclass(frozen=True)
class SensorResponse:
    """One rangefinder as calibrated."""

    stream: str
    angle_deg: Estimate
    lever_x_m: Estimate
    lever_y_m: Estimate
    bias_m: Estimate
    scale: Estimate
    incidence_noise_m: Estimate
    correlation: float
    inflation: float
    codes: tuple[CodeNoise, ...]
    #: Per wall of :data:`WALLS`: how far this sensor sees it moved towards the robot, when it does.
    wall_offsets_m: tuple[Estimate | None, Estimate | None, Estimate | None, Estimate | None]
    #: Share of the sensor's readings that are zero (no range; the filter refuses them by range).
    zero_fraction: float = 0.0
    #: Share of its kept readings beyond :data:`TAIL_SIGMAS` of their noise (outliers).
    outlier_fraction: float = 0.0


@dataclass(frozen=True)
class RangefinderCalibration:
    """The arena as the rangefinders see it and each rangefinder's response (see module docstring)."""

    logs: tuple[str, ...]
    latency_s: Estimate
    arena_rotation_deg: Estimate
    arena_centre_m: tuple[Estimate, Estimate]
    arena_half_size_m: tuple[Estimate, Estimate]
    sensors: tuple[SensorResponse, ...]
    warnings: tuple[str, ...]
    median_abs_residual_m: float
    tail_fraction: float
    #: Why the fitted mounting is not determined (a sensor that saw walls of one axis only), or
    #: empty: then the fit's figures go in the profile.
    undetermined: tuple[str, ...] = ()
    #: Per log of ``logs``: the heading of the sensors' frame against the ground truth's [rad].
    heading_offsets_rad: tuple[float, ...] = ()
    #: How much the latency differs between the logs (:func:`latency_spread`); None: fewer than two logs judged.
    latency_spread_s: Estimate | None = None
    #: Per log of ``logs``: its own best latency with the fit's other figures held [s] (NaN: not judged,
    #: too few readings or a spread flat over the latency grid, see :func:`log_latencies`).
    log_latencies_s: tuple[float, ...] = ()

    def offset_rad(self, log_name: str) -> float | None:
        """The fitted heading offset of a log (sensors' frame relative to ground truth) [rad]."""
        if log_name in self.logs and len(self.heading_offsets_rad) == len(self.logs):
            return self.heading_offsets_rad[self.logs.index(log_name)]
        return None

    @property
    def determined(self) -> bool:
        """Whether every sensor saw walls of both axes (:data:`MIN_AXIS_READINGS` readings each),
        so that its angle, lever arm, offset and scale are fixed by the logs."""
        return not self.undetermined

    @property
    def heavy_tailed(self) -> bool:
        """Whether more than :data:`HEAVY_TAIL_FRACTION` of the used readings lie beyond
        :data:`TAIL_SIGMAS` of their noise: biased walls, multipath and late readings, which a
        Gaussian range model would let pull the state."""
        return self.tail_fraction > HEAVY_TAIL_FRACTION

    def outline(self) -> list[list[float]]:
        """The arena's corners in the ground-truth frame, counter-clockwise [m]."""
        phi = math.radians(self.arena_rotation_deg.value)
        cx, cy = (e.value for e in self.arena_centre_m)
        hx, hy = (e.value for e in self.arena_half_size_m)
        c, s = math.cos(phi), math.sin(phi)
        return [[cx + c * u - s * v, cy + s * u + c * v] for u, v in ((hx, hy), (-hx, hy), (-hx, -hy), (hx, -hy))]

    def config_updates(self) -> dict:
        """The ``tof`` sensor entries and ``arena`` outline for a profile."""
        sensors = []
        for s in self.sensors:
            used = [c for c in s.codes if c.used]
            sensors.append({
                "stream": s.stream, "angle_deg": s.angle_deg.value, "lever_x_m": s.lever_x_m.value,
                "lever_y_m": s.lever_y_m.value, "range_bias_m": s.bias_m.value, "range_scale": s.scale.value,
                "noise_m": min(c.noise_m.value for c in used) * s.inflation if used else 0.05,
                "incidence_noise_m": s.incidence_noise_m.value * s.inflation, "latency_s": self.latency_s.value,
                "latency_std_s": self.latency_spread_s.value if self.latency_spread_s is not None else 0.0,
                "status": [{"code": c.code, "noise_m": c.noise_m.value * s.inflation} for c in used],
                "wall_offsets": [{"wall": OUTLINE_SIDE[w], "offset_m": e.value}
                                 for w, e in enumerate(s.wall_offsets_m) if e is not None],
            })
        gating = {"tof_huber_k": HEAVY_TAIL_HUBER_K, "chi2_gate": HEAVY_TAIL_CHI2_GATE} if self.heavy_tailed else {}
        return {"tof": {"sensors": sensors}, "arena": {"outline": self.outline()}, "gating": gating}

    def to_dict(self) -> dict:
        """Every figure with its uncertainty and source (JSON-ready)."""
        return {
            "logs": list(self.logs), "latency_s": self.latency_s.to_dict(),
            "latency_spread_s": self.latency_spread_s.to_dict() if self.latency_spread_s is not None else None,
            "log_latencies_s": dict(zip(self.logs, self.log_latencies_s)),
            "arena_rotation_deg": self.arena_rotation_deg.to_dict(),
            "arena_centre_m": [e.to_dict() for e in self.arena_centre_m],
            "arena_half_size_m": [e.to_dict() for e in self.arena_half_size_m],
            "outline_m": self.outline(), "median_abs_residual_m": self.median_abs_residual_m,
            "tail_fraction": self.tail_fraction, "heavy_tailed": self.heavy_tailed,
            "sensors": [{
                "stream": s.stream, "angle_deg": s.angle_deg.to_dict(), "lever_x_m": s.lever_x_m.to_dict(),
                "lever_y_m": s.lever_y_m.to_dict(), "bias_m": s.bias_m.to_dict(), "scale": s.scale.to_dict(),
                "incidence_noise_m": s.incidence_noise_m.to_dict(), "lag_one_correlation": s.correlation,
                "noise_inflation": s.inflation, "zero_fraction": s.zero_fraction,
                "outlier_fraction": s.outlier_fraction,
                "wall_offsets_m": {w: e.to_dict() for w, e in zip(WALLS, s.wall_offsets_m) if e is not None},
                "status": [{"code": c.code, "readings": c.n, "noise_m": c.noise_m.to_dict(), "used": c.used,
                            "why": c.why} for c in s.codes],
            } for s in self.sensors],
            "warnings": list(self.warnings), "undetermined": list(self.undetermined),
            "findings": self.lines(),
        }

    def lines(self) -> list[str]:
        """What a user reads after ``calibrate``: every figure, and what to fix."""
        e = self.arena_centre_m
        h = self.arena_half_size_m
        out = [f"arena as the ranges see it: rotated {self.arena_rotation_deg.value:+.2f} +- "
               f"{self.arena_rotation_deg.std:.2f} deg, centre ({e[0].value:+.3f}, {e[1].value:+.3f}) m, "
               f"half sizes {h[0].value:.3f} x {h[1].value:.3f} m  [{self.arena_rotation_deg.source}]",
               f"ToF latency {self.latency_s.value:.2f} s (best of {', '.join(f'{v:g}' for v in LATENCY_GRID_S)} s)"
               + (f"; it differs between the logs by {self.latency_spread_s.value:.3f} +- "
                  f"{self.latency_spread_s.std:.3f} s (per log "
                  + ", ".join(f"{n} {v:.2f}" for n, v in zip(self.logs, self.log_latencies_s) if math.isfinite(v))
                  + " s" + "".join(f"; {n} not judged" for n, v in zip(self.logs, self.log_latencies_s)
                                   if not math.isfinite(v))
                  + "): the profile's latency_std_s, which widens readings whose range changes fast"
                  if self.latency_spread_s is not None else
                  "; with fewer than two logs whose residuals tell their latency (enough readings, a spread "
                  "that changes with it), how much it differs between runs is not known (latency_std_s 0)"),
               f"median |residual| {100 * self.median_abs_residual_m:.2f} cm"]
        walls = WALLS
        if self.heavy_tailed:
            out.append(f"{100 * self.tail_fraction:.1f}% of the kept readings lie beyond {TAIL_SIGMAS:g} sigma "
                       f"(a Gaussian gives 0.006%): heavy-tailed ranges, so the profile down-weights ToF "
                       f"innovations above {HEAVY_TAIL_HUBER_K:g} sigma (gating.tof_huber_k) and gates at "
                       f"chi2 {HEAVY_TAIL_CHI2_GATE:g}")
        for s in self.sensors:
            out.append(f"{s.stream}: angle {s.angle_deg.value:.2f} deg, lever ({s.lever_x_m.value:+.3f}, "
                       f"{s.lever_y_m.value:+.3f}) m, reading = {s.scale.value:.4f} range {s.bias_m.value:+.4f} m, "
                       f"+{s.incidence_noise_m.value * 1000:.0f} mm x tan(incidence); successive errors correlate "
                       f"{s.correlation:.2f}: noise x{s.inflation:.2f}; {100 * s.zero_fraction:.2f}% zero readings, "
                       f"{100 * s.outlier_fraction:.1f}% outliers (beyond {TAIL_SIGMAS:g} sigma)")
            for c in s.codes:
                out.append(f"  status {c.code}: {c.n} readings, {c.noise_m.value * 1000:.1f} mm square on: "
                           f"{'kept' if c.used else 'not used'} ({c.why})")
            for w, e in zip(walls, s.wall_offsets_m):
                if e is not None:
                    out.append(f"  {s.stream} reads the {w} wall {abs(e.value):.3f} +- {e.std:.3f} m "
                               f"{'short' if e.value > 0 else 'long'}: it sees that wall displaced (in the profile "
                               "as its wall_offsets)")
        out += [f"warning: {w}" for w in self.warnings]
        return out


def _zero_fraction(logs: list[SensorLog], stream: str) -> float:
    """Share of ``stream``'s readings in ``logs`` that report a range of zero."""
    zeros = total = 0
    for log in logs:
        s = log.stream(stream)
        if s is None or s.values.shape[1] < 1:
            continue
        v = s.values[s.is_reading, 0]
        zeros += int(np.sum(v == 0.0))
        total += int(v.size)
    return zeros / total if total else 0.0


def calibrate_rangefinders(logs: list[SensorLog], streams: tuple[str, ...], nominal_deg: tuple[float, ...],
                           centre_m: tuple[float, float] = (0.0, 0.0), half_m: tuple[float, float] = (1.22, 1.22),
                           reference: int = 0) -> RangefinderCalibration:
    """Fit the arena (nominally centred at ``centre_m`` with half sizes ``half_m``) and the
    rangefinders of ``streams`` (nominally at ``nominal_deg``) to the ground truth of ``logs``.

    ``reference`` is the sensor whose angle is held at its nominal value. Raises ValueError when
    no log has ToF readings at valid ground truth.
    """
    nominal = np.radians(np.asarray(nominal_deg, float))
    fits = [fit(logs, streams, nominal_deg, centre_m, half_m, lat, reference) for lat in LATENCY_GRID_S]
    best = min(fits, key=lambda f: f.cost)
    # A wall one sensor sees displaced pulls the whole fit (heading offsets, latency, the arena):
    # give each such (sensor, wall) an offset of its own and fit again.
    first = best.readings
    pred, wall, _ = cast(best.p, best.layout, first, nominal)
    r0 = first.range_m - pred
    displaced = tuple((si, w) for si in range(len(streams)) for w in range(4)
                      if ((first.sensor == si) & (wall == w)).sum() >= MIN_CODE_READINGS
                      and abs(float(np.median(r0[(first.sensor == si) & (wall == w)]))) > DISPLACED_WALL_M)
    # A status code whose readings carry no range (garbage) pulls even a robust fit: refit without it.
    garbage = {(si, int(c)): robust_std(r0[(first.sensor == si) & (first.status == c)])
               for si in range(len(streams)) for c in np.unique(first.status[first.sensor == si])
               if ((first.sensor == si) & (first.status == c)).sum() >= 5
               and robust_std(r0[(first.sensor == si) & (first.status == c)]) > MAX_CODE_NOISE_M}
    if displaced or garbage:
        fits = [fit(logs, streams, nominal_deg, centre_m, half_m, lat, reference, displaced, frozenset(garbage))
                for lat in LATENCY_GRID_S]
        best = min(fits, key=lambda f: f.cost)
    costs = np.array([f.cost for f in fits])
    d, p, lay = best.readings, best.p, best.layout
    pred, wall, cos_inc = cast(p, lay, d, nominal)
    r = d.range_m - pred
    src = join_sources(d.log_names)
    with np.errstate(invalid="ignore"):  # a figure held or at a bound has no variance: NaN std
        sd = np.sqrt(np.diag(best.covariance))
    warnings: list[str] = []
    n_all = int(r.size)

    def est(i: int, scale: float = 1.0, offset: float = 0.0, name: str = "", unit: str = "m") -> Estimate:
        if best.at_bound[i] and name:
            warnings.append(f"{name} is at the bound of its fit ({offset + scale * p[i]:.4g}): "
                            "the logs do not determine it")
        return Estimate(offset + scale * float(p[i]), abs(scale) * float(sd[i]), n_all, src, unit=unit,
                        at_bound=bool(best.at_bound[i]))

    # The latency's uncertainty: the half width of the grid points within one loss unit of the best.
    near = np.array(LATENCY_GRID_S)[costs <= costs.min() + 1.0]
    latency = Estimate(best.latency_s, float(near.max() - near.min()) / 2.0, n_all, src, unit="s")
    sensors = []
    square_on = cos_inc >= math.cos(math.radians(SQUARE_ON_DEG))
    tan_inc = np.sqrt(np.clip(1.0 - cos_inc**2, 0.0, None)) / np.maximum(cos_inc, 1e-6)
    for si, stream in enumerate(streams):
        base = 5 + lay.n_logs + 5 * si
        mine = d.sensor == si
        rho = lag_one_correlation(d.t_s[mine] + 1e4 * d.log[mine], r[mine])
        # Correlated readings are worth fewer independent ones: n (1 - rho) / (1 + rho).
        independent = (1.0 - max(rho, 0.0)) / (1.0 + max(rho, 0.0))
        codes = []
        judged, rare = [], []
        for code in np.unique(d.status[mine]):
            m = mine & (d.status == code) & square_on
            n = int(m.sum())
            noise = max(robust_std(r[m]), MIN_NOISE_M) if n else math.nan
            (judged if n >= MIN_CODE_READINGS else rare).append((int(code), n, noise))
        for code, n, noise in judged:
            used = noise <= MAX_CODE_NOISE_M
            why = ("its residuals are within the noise bound" if used else
                   f"spread above {MAX_CODE_NOISE_M * 1000:.0f} mm: no range information")
            codes.append(CodeNoise(code, n, Estimate(noise, noise / math.sqrt(max(2 * n * independent, 1)), n, src,
                                                     unit="m", method="1.4826 MAD of the residuals square on"),
                                   used, why))
        # Too few readings to judge a code: keep it, weighted as the sensor's noisiest kept code
        # (dropping it would blind the filter wherever the sensor reports it, as a held-out
        # circuit showed: 6 s of two sensors' readings refused, 0.85 m of error).
        widest = max((c.noise_m.value for c in codes if c.used), default=RARE_CODE_NOISE_M)
        for code, n, noise in rare:
            value = max(noise, widest) if math.isfinite(noise) else widest
            every = r[mine & (d.status == code)]  # at any incidence: enough to tell garbage
            if every.size >= 5 and robust_std(every) > MAX_CODE_NOISE_M:
                codes.append(CodeNoise(code, n, Estimate(robust_std(every), math.nan, int(every.size), src, unit="m",
                                                         method="1.4826 MAD of the residuals at any incidence"),
                                       False, f"spread above {MAX_CODE_NOISE_M * 1000:.0f} mm: no range information"))
                continue
            codes.append(CodeNoise(code, n, Estimate(value, math.nan, n, src, unit="m",
                                                     method="the sensor's noisiest kept code (too few readings)"),
                                   True, f"fewer than {MIN_CODE_READINGS} readings square on: kept, "
                                         "weighted as the sensor's noisiest code"))
        for (gs, code), spread in garbage.items():
            if gs == si:
                n = int(((first.sensor == si) & (first.status == code)).sum())
                codes.append(CodeNoise(code, n, Estimate(spread, math.nan, n, src, unit="m",
                                                         method="1.4826 MAD of the first fit's residuals"),
                                       False, f"spread above {MAX_CODE_NOISE_M * 1000:.0f} mm: no range information "
                                              "(left out of the fit)"))
        codes.sort(key=lambda c: c.code)
        best_noise = min((c.noise_m.value for c in codes if c.used), default=math.nan)
        oblique = mine & ~square_on & (np.abs(r) < INLIER_M) & (tan_inc < 2.0)
        k = math.nan
        if oblique.sum() >= MIN_CODE_READINGS:
            k = robust_std(r[oblique]) ** 2 - (best_noise if math.isfinite(best_noise) else 0.0) ** 2
            k = math.sqrt(max(k, 0.0)) / float(np.median(tan_inc[oblique]))
        inflation = float(np.clip(math.sqrt((1.0 + max(rho, 0.0)) / (1.0 - min(max(rho, 0.0), 0.99))), 1.0,
                                  MAX_CORRELATION_INFLATION))
        start = 5 + lay.n_logs + 5 * lay.n_sensors
        wall_offsets = tuple(est(start + lay.displaced.index((si, w)), name=f"{stream} {WALLS[w]} wall offset")
                             if (si, w) in lay.displaced else None for w in range(4))
        sensors.append(SensorResponse(
            stream, est(base, math.degrees(1.0), nominal_deg[si], f"{stream} angle", "deg"),
            est(base + 1, name=f"{stream} lever x"), est(base + 2, name=f"{stream} lever y"),
            est(base + 3, name=f"{stream} bias"), est(base + 4, name=f"{stream} scale", unit=""),
            Estimate(k if math.isfinite(k) else 0.0, math.nan, int(oblique.sum()), src, unit="m"), rho, inflation,
            tuple(codes), wall_offsets, zero_fraction=_zero_fraction(logs, stream)))
        if not any(c.used for c in codes):
            warnings.append(f"{stream}: no status code reads within {MAX_CODE_NOISE_M * 1000:.0f} mm; "
                            "its readings are weighted at 5 cm")
    # Share of the used readings beyond TAIL_SIGMAS of their code's noise (with incidence).
    noise = np.full(r.size, np.nan)
    for si, s in enumerate(sensors):
        for c in s.codes:
            if c.used:
                m = (d.sensor == si) & (d.status == c.code)
                noise[m] = np.hypot(c.noise_m.value, s.incidence_noise_m.value * np.minimum(tan_inc[m], 2.0))
    used = np.isfinite(noise) & np.isfinite(r)
    beyond = np.abs(r) > TAIL_SIGMAS * np.where(used, noise, np.inf)
    tail = float(np.mean(beyond[used])) if used.any() else 0.0
    sensors = [replace(s, outlier_fraction=float(np.mean(beyond[used & (d.sensor == si)]))
                       if (used & (d.sensor == si)).any() else 0.0) for si, s in enumerate(sensors)]
    close = np.abs(r) < INLIER_M
    undetermined = tuple(
        f"{stream} saw walls of one axis only ({n_x} readings on the x walls, {n_y} on the y walls; "
        f"{MIN_AXIS_READINGS} of each needed): log a turn or a rotation"
        for si, stream in enumerate(streams)
        for n_x, n_y in [(int((close & (d.sensor == si) & (wall <= 1)).sum()),
                          int((close & (d.sensor == si) & (wall >= 2)).sum()))]
        if min(n_x, n_y) < MIN_AXIS_READINGS)
    per_log = log_latencies(best, [f.readings for f in fits], nominal)
    return RangefinderCalibration(
        d.log_names, latency, est(0, math.degrees(1.0), 0.0, "arena rotation", "deg"),
        (est(1, name="arena centre x"), est(2, name="arena centre y")),
        (est(3, name="arena half size x"), est(4, name="arena half size y")), tuple(sensors), tuple(warnings),
        float(np.median(np.abs(r[np.isfinite(r)]))), tail, undetermined, tuple(float(v) for v in lay.offsets(p)),
        latency_spread(per_log, best.latency_s, src), tuple(float(v) for v in per_log))
