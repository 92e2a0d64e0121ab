"""Time-of-Flight geometry: mounting angles and lever arms, wall positions, per-log heading offsets.

Every new ToF reading taken where the ground truth is valid is compared with the range a beam
from the sensor's mounting point would travel to the nearest wall of a rectangular arena:

    psi    = yaw_gt + offset[log]                 (sensors' heading in the arena frame)
    origin = p_gt + R(psi) lever[sensor]
    range  = distance from origin along psi + angle[sensor] to the rectangle

``offset[log]`` is real: the motion-capture rigid body's heading differs from the sensors' by
a constant that changes between sessions (a few degrees). Without it the fit trades heading
against lever arms and returns levers of several centimetres; with it the problem is well
conditioned. The offsets absorb any common rotation of the sensors, so one sensor's angle is
held at its nominal value as the reference.

The fit is :func:`scipy.optimize.least_squares` with a soft-L1 loss (scale 2 cm: beams through
wall holes and ground-truth glitches do not pull it) inside physical bounds.

Any other arena (a polygon outline, obstacles, explicit wall segments: ``TofFitSettings.walls``)
is taken as mapped: the ranges are ray cast against its segments (:func:`arenaloc.arena.ray_casts`,
whose derivatives in the beam's origin and direction give the Jacobian), and only the mounting
and the heading offsets are fitted, not the walls.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

import numpy as np

from ..arena import ray_casts
from ..log import TOF_STREAMS, SensorLog
from .common import Estimate, Truth, join_sources, truth

#: A residual larger than this is an outlier [m].
OUTLIER_M = 0.05
#: Scale of the soft-L1 loss [m].
LOSS_SCALE_M = 0.02


@dataclass(frozen=True)
class TofFitSettings:
    """Nominal geometry and the bounds of the fit."""

    nominal_angles_deg: tuple[float, ...] = (90.0, 180.0, -90.0)
    nominal_half_size_m: float = 1.2
    wall_tolerance_m: float = 0.1
    lever_bound_m: float = 0.15
    angle_tolerance_deg: float = 10.0
    reference_sensor: int = 0
    offset_search_deg: float = 180.0
    offset_bound_deg: float = 20.0
    before_half_size_m: float = 1.22
    min_range_m: float = 0.04
    max_range_m: float = 3.5
    valid_status: tuple[int, ...] = (0,)
    streams: tuple[str, ...] = TOF_STREAMS
    #: Wall segments ``x0, y0, x1, y1`` of a mapped arena that is not a plain rectangle (kept
    #: fixed); empty: a rectangle whose four walls are fitted around ``nominal_half_size_m``.
    walls: tuple[tuple[float, float, float, float], ...] = ()


@dataclass(frozen=True, eq=False)
class TofData:
    """ToF readings paired with ground truth.

    ``x, y, yaw`` are the ground truth at each reading (yaw unwrapped), ``log`` the index into
    ``log_names``, ``sensor`` the index into the settings' streams.
    """

    log_names: tuple[str, ...]
    log: np.ndarray
    sensor: np.ndarray
    range_m: np.ndarray
    signal: np.ndarray
    ambient: np.ndarray
    t_row: np.ndarray
    t_phys: np.ndarray
    x: np.ndarray
    y: np.ndarray
    yaw: np.ndarray
    truths: tuple[Truth, ...] = field(repr=False, default=())

    def __len__(self) -> int:
        return int(self.range_m.size)

    def with_lag(self, lag_s: float) -> TofData:
        """The same readings with ground truth taken ``lag_s`` earlier (latency ``lag_s``)."""
        x, y, yaw = self.x.copy(), self.y.copy(), self.yaw.copy()
        for i, tr in enumerate(self.truths):
            m = self.log == i
            x[m], y[m], yaw[m] = tr.at(self.t_phys[m] - lag_s)
        return TofData(self.log_names, self.log, self.sensor, self.range_m, self.signal, self.ambient, self.t_row,
                       self.t_phys, x, y, yaw, self.truths)

    def subset(self, mask: np.ndarray, reindex: bool = False) -> TofData:
        """Rows where ``mask``; with ``reindex`` the logs left are renumbered 0.."""
        log = self.log[mask]
        names, truths = self.log_names, self.truths
        if reindex:
            keep = np.unique(log)
            remap = np.full(len(self.log_names), -1)
            remap[keep] = np.arange(keep.size)
            log = remap[log]
            names = tuple(self.log_names[k] for k in keep)
            truths = tuple(self.truths[k] for k in keep) if self.truths else ()
        return TofData(names, log, self.sensor[mask], self.range_m[mask], self.signal[mask], self.ambient[mask],
                       self.t_row[mask], self.t_phys[mask], self.x[mask], self.y[mask], self.yaw[mask], truths)


def collect(logs: list[SensorLog], settings: TofFitSettings = TofFitSettings()) -> TofData:
    """Every new, valid ToF reading of ``logs`` at a row where the ground truth is valid."""
    cols = {k: [] for k in ("log", "sensor", "range", "signal", "ambient", "t", "tp", "x", "y", "yaw")}
    names, truths = [], []
    for log in logs:
        tr = truth(log)
        if tr is None:
            continue
        li = len(names)
        got = False
        for si, name in enumerate(settings.streams):
            s = log.stream(name)
            if s is None:
                continue
            rows = np.flatnonzero(s.is_reading)
            v = s.values[rows]
            ok = tr.valid[rows] & np.isfinite(v[:, 0])
            ok &= (v[:, 0] >= settings.min_range_m) & (v[:, 0] <= settings.max_range_m)
            if v.shape[1] >= 4:
                ok &= np.isin(v[:, 3], settings.valid_status)
            rows, v = rows[ok], v[ok]
            if rows.size == 0:
                continue
            got = True
            cols["log"].append(np.full(rows.size, li))
            cols["sensor"].append(np.full(rows.size, si))
            cols["range"].append(v[:, 0])
            cols["ambient"].append(v[:, 1] if v.shape[1] > 1 else np.full(rows.size, np.nan))
            cols["signal"].append(v[:, 2] if v.shape[1] > 2 else np.full(rows.size, np.nan))
            cols["t"].append(log.t_s[rows])
            cols["tp"].append(tr.t_phys[rows])
            cols["x"].append(tr.x[rows])
            cols["y"].append(tr.y[rows])
            cols["yaw"].append(tr.yaw[rows])
        if got:
            names.append(log.name)
            truths.append(tr)
    if not names:
        raise ValueError("no log has ToF readings with valid ground truth")
    c = {k: np.concatenate(v) for k, v in cols.items()}
    return TofData(tuple(names), c["log"].astype(int), c["sensor"].astype(int), c["range"], c["signal"], c["ambient"],
                   c["t"], c["tp"], c["x"], c["y"], c["yaw"], tuple(truths))


@dataclass(frozen=True, eq=False)
class Geometry:
    """Sensor mounting, arena and per-log heading offsets (radians, metres).

    ``walls`` are the rectangle's ``x_min, x_max, y_min, y_max`` (fitted); with ``segments`` (a
    mapped arena's fixed walls, (W, 4)) the beams are cast against those and ``walls`` is their
    bounding box, for reference only.
    """

    angles_rad: np.ndarray
    lever_x_m: np.ndarray
    lever_y_m: np.ndarray
    walls: tuple[float, float, float, float]  # x_min, x_max, y_min, y_max
    offsets_rad: np.ndarray
    segments: np.ndarray | None = None


def _origins(g: Geometry, d: TofData):  # noqa: ANN202 - a tuple of arrays, named where used
    """Sensor index, heading cos/sin, lever arm, beam origin and beam direction of every reading."""
    s = d.sensor
    psi = d.yaw + g.offsets_rad[d.log]
    c, sn = np.cos(psi), np.sin(psi)
    lx, ly = g.lever_x_m[s], g.lever_y_m[s]
    ox = d.x + c * lx - sn * ly
    oy = d.y + sn * lx + c * ly
    return s, c, sn, lx, ly, ox, oy, psi + g.angles_rad[s]


def _beams(g: Geometry, d: TofData):  # noqa: ANN202 - a tuple of arrays, named where used
    """Beam origins and directions of every reading, and the range to each wall family of the rectangle."""
    s, c, sn, lx, ly, ox, oy, a = _origins(g, d)
    ux, uy = np.cos(a), np.sin(a)
    x0, x1, y0, y1 = g.walls
    with np.errstate(divide="ignore", invalid="ignore"):
        tx = np.where(ux > 1e-12, (x1 - ox) / ux, np.where(ux < -1e-12, (x0 - ox) / ux, np.inf))
        ty = np.where(uy > 1e-12, (y1 - oy) / uy, np.where(uy < -1e-12, (y0 - oy) / uy, np.inf))
    return s, c, sn, lx, ly, ux, uy, tx, ty


def _cast(g: Geometry, d: TofData):  # noqa: ANN202 - origins and RayHits
    """The beams of every reading cast against the mapped arena's segments."""
    s, c, sn, lx, ly, ox, oy, a = _origins(g, d)
    return (s, c, sn, lx, ly), ray_casts(g.segments, ox, oy, a)


def predict(g: Geometry, d: TofData) -> np.ndarray:
    """Predicted range of every reading (inf when the beam origin is outside the arena)."""
    if g.segments is not None:
        return _cast(g, d)[1].range_m
    *_, tx, ty = _beams(g, d)
    r = np.minimum(tx, ty)
    return np.where(r > 0, r, np.inf)


def predict_with_jacobian(g: Geometry, d: TofData, lay: _Layout) -> tuple[np.ndarray, np.ndarray]:
    """Predicted ranges and their derivatives with respect to the packed fit parameters."""
    if g.segments is not None:
        (s, c, sn, lx, ly), hits = _cast(g, d)
        r, d_a = hits.range_m, hits.d_range_d_theta
        d_ox, d_oy = hits.d_range_d_xy[:, 0], hits.d_range_d_xy[:, 1]
    else:
        s, c, sn, lx, ly, ux, uy, tx, ty = _beams(g, d)
        with np.errstate(divide="ignore", invalid="ignore"):
            on_x = tx <= ty
            r = np.where(on_x, tx, ty)
            # Hit on a wall x = X: r = (X - ox) / ux; on a wall y = Y: r = (Y - oy) / uy.
            inv = np.where(on_x, 1.0 / ux, 1.0 / uy)
            d_a = np.where(on_x, r * uy / ux, -r * ux / uy)
            d_ox = np.where(on_x, -inv, 0.0)
            d_oy = np.where(on_x, 0.0, -inv)
    d_lx = d_ox * c + d_oy * sn
    d_ly = -d_ox * sn + d_oy * c
    d_psi = d_ox * (-sn * lx - c * ly) + d_oy * (c * lx - sn * ly) + d_a
    n = r.size
    J = np.zeros((n, lay.n))
    rows = np.arange(n)
    for k, i in enumerate(lay.free_angles):
        m = s == i
        J[m, lay.ia + k] = d_a[m]
    J[rows, lay.ilx + s] = d_lx
    J[rows, lay.ily + s] = d_ly
    if lay.n_walls:
        wall = np.where(on_x, np.where(ux > 0, 1, 0), np.where(uy > 0, 3, 2))
        J[rows, lay.iw + wall] = inv
    J[rows, lay.io + d.log] = d_psi
    bad = ~np.isfinite(r) | (r <= 0)
    J[bad] = 0.0
    r = np.where(bad, np.inf, r)
    return r, J


def incidence_deg(g: Geometry, d: TofData) -> np.ndarray:
    """Angle between each beam and the normal of the wall it meets [deg]."""
    if g.segments is not None:
        return np.degrees(np.arccos(np.clip(_cast(g, d)[1].cos_incidence, 0.0, 1.0)))
    *_, ox, oy, a = _origins(g, d)
    ux, uy = np.cos(a), np.sin(a)
    x0, x1, y0, y1 = g.walls
    with np.errstate(divide="ignore", invalid="ignore"):
        tx = np.where(ux > 0, (x1 - ox) / ux, (x0 - ox) / ux)
        ty = np.where(uy > 0, (y1 - oy) / uy, (y0 - oy) / uy)
    on_x = np.abs(tx) < np.abs(ty)
    return np.degrees(np.arccos(np.clip(np.where(on_x, np.abs(ux), np.abs(uy)), 0.0, 1.0)))


def _robust_cost(r: np.ndarray, scale: float = LOSS_SCALE_M) -> float:
    r = np.where(np.isfinite(r), r, 10.0)
    return float(np.sum(2.0 * (np.sqrt(1.0 + (r / scale) ** 2) - 1.0)))


def nominal_geometry(n_logs: int, settings: TofFitSettings, half_size: float | None = None) -> Geometry:
    """Nominal angles, sensors at the centre, no heading offsets; the mapped arena's walls, else a
    square of half side ``half_size`` (default ``settings.nominal_half_size_m``)."""
    h = settings.nominal_half_size_m if half_size is None else half_size
    n = len(settings.streams)
    angles = np.radians(np.array(settings.nominal_angles_deg[:n], float))
    if settings.walls:
        seg = np.array(settings.walls, dtype=float).reshape(-1, 4)
        xs, ys = seg[:, [0, 2]], seg[:, [1, 3]]
        box = (float(xs.min()), float(xs.max()), float(ys.min()), float(ys.max()))
        return Geometry(angles, np.zeros(n), np.zeros(n), box, np.zeros(n_logs), seg)
    return Geometry(angles, np.zeros(n), np.zeros(n), (-h, h, -h, h), np.zeros(n_logs))


def search_offsets(d: TofData, g: Geometry, settings: TofFitSettings, step_deg: float = 1.0) -> np.ndarray:
    """Per-log heading offset minimising the robust cost over a grid (a start for the fit)."""
    lim = settings.offset_search_deg
    grid = np.radians(np.arange(-lim, lim, step_deg))
    out = np.zeros(len(d.log_names))
    for li in range(len(d.log_names)):
        sub = d.subset(d.log == li)
        sub0 = TofData(sub.log_names, np.zeros(len(sub), int), sub.sensor, sub.range_m, sub.signal, sub.ambient,
                       sub.t_row, sub.t_phys, sub.x, sub.y, sub.yaw)
        costs = []
        for off in grid:
            gg = replace(g, offsets_rad=np.array([off]))
            costs.append(_robust_cost(predict(gg, sub0) - sub0.range_m))
        k = int(np.argmin(costs))
        # Refine around the best grid point.
        fine = grid[k] + np.radians(np.arange(-step_deg, step_deg + 1e-9, 0.1))
        fc = [_robust_cost(predict(replace(g, offsets_rad=np.array([o])), sub0) - sub0.range_m) for o in fine]
        out[li] = fine[int(np.argmin(fc))]
    return out


class _Layout:
    """Packing of the fit's parameters into one vector (the four rectangle walls only when they
    are fitted: ``fixed`` holds a mapped arena's walls otherwise)."""

    def __init__(self, n_sensors: int, n_logs: int, reference: int, fixed: Geometry | None = None):
        self.ns, self.nl, self.ref = n_sensors, n_logs, reference
        self.fixed = fixed if fixed is not None and fixed.segments is not None else None
        self.n_walls = 0 if self.fixed is not None else 4
        self.free_angles = [i for i in range(n_sensors) if i != reference]
        self.ia = 0
        self.ilx = len(self.free_angles)
        self.ily = self.ilx + n_sensors
        self.iw = self.ily + n_sensors
        self.io = self.iw + self.n_walls
        self.n = self.io + n_logs

    def unpack(self, p: np.ndarray, nominal: np.ndarray) -> Geometry:
        ang = nominal.copy()
        ang[self.free_angles] = nominal[self.free_angles] + p[self.ia:self.ilx]
        if self.fixed is not None:
            return Geometry(ang, p[self.ilx:self.ily], p[self.ily:self.iw], self.fixed.walls, p[self.io:self.n],
                            self.fixed.segments)
        return Geometry(ang, p[self.ilx:self.ily], p[self.ily:self.iw], tuple(float(v) for v in p[self.iw:self.io]),
                        p[self.io:self.n])

    def pack(self, g: Geometry, nominal: np.ndarray) -> np.ndarray:
        walls = np.array(g.walls) if self.n_walls else np.zeros(0)
        return np.r_[g.angles_rad[self.free_angles] - nominal[self.free_angles], g.lever_x_m, g.lever_y_m,
                     walls, g.offsets_rad]

    def names(self, streams: tuple[str, ...], logs: tuple[str, ...]) -> list[str]:
        return ([f"angle_{streams[i]}" for i in self.free_angles] + [f"lever_x_{s}" for s in streams]
                + [f"lever_y_{s}" for s in streams] + ["x_min", "x_max", "y_min", "y_max"][:self.n_walls]
                + [f"offset_{n}" for n in logs])


def fit_geometry(d: TofData, settings: TofFitSettings = TofFitSettings(), start: Geometry | None = None,
                 ) -> tuple[Geometry, np.ndarray, object, _Layout]:
    """Least-squares fit of the geometry to ``d``.

    Returns ``(geometry, covariance of the packed parameters, scipy result, layout)``.
    """
    from scipy.optimize import least_squares

    ns, nl = len(settings.streams), len(d.log_names)
    nominal = np.radians(np.array(settings.nominal_angles_deg[:ns], float))
    if start is None:
        g0 = nominal_geometry(nl, settings)
        g0 = replace(g0, offsets_rad=search_offsets(d, g0, settings))
    else:
        g0 = start
    lay = _Layout(ns, nl, settings.reference_sensor, g0)
    p0 = lay.pack(g0, nominal)
    h, tol = settings.nominal_half_size_m, settings.wall_tolerance_m
    dang, lev = math.radians(settings.angle_tolerance_deg), settings.lever_bound_m
    dof = math.radians(settings.offset_bound_deg)
    off0 = g0.offsets_rad
    walls_lo, walls_hi = [-h - tol, h - tol, -h - tol, h - tol], [-h + tol, h + tol, -h + tol, h + tol]
    lo = np.r_[np.full(len(lay.free_angles), -dang), np.full(2 * ns, -lev), walls_lo[:lay.n_walls], off0 - dof]
    hi = np.r_[np.full(len(lay.free_angles), dang), np.full(2 * ns, lev), walls_hi[:lay.n_walls], off0 + dof]
    p0 = np.clip(p0, lo + 1e-9, hi - 1e-9)

    cache: dict = {}

    def evaluate(p: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        key = p.tobytes()
        if cache.get("key") != key:
            pred, J = predict_with_jacobian(lay.unpack(p, nominal), d, lay)
            r = pred - d.range_m
            fin = np.isfinite(r)
            cache.update(key=key, r=np.where(fin, r, 1.0), J=np.where(fin[:, None], J, 0.0))
        return cache["r"], cache["J"]

    res = least_squares(lambda p: evaluate(p)[0], p0, jac=lambda p: evaluate(p)[1], bounds=(lo, hi),
                        loss="soft_l1", f_scale=LOSS_SCALE_M, x_scale=0.01, method="trf",
                        tr_solver="lsmr")
    g = lay.unpack(res.x, nominal)
    r = -res.fun  # measured - predicted
    inl = np.abs(r) < OUTLIER_M
    J = res.jac[inl]
    free = ~res.active_mask.astype(bool)
    cov = np.full((lay.n, lay.n), np.nan)
    dof_n = max(1, int(inl.sum()) - int(free.sum()))
    sigma2 = float(np.sum(r[inl] ** 2) / dof_n)
    try:
        Jf = J[:, free]
        cov_f = np.linalg.inv(Jf.T @ Jf) * sigma2
        cov[np.ix_(free, free)] = cov_f
    except np.linalg.LinAlgError:
        pass
    return g, cov, res, lay


@dataclass(frozen=True)
class ResidualStats:
    """Residual summary of one log (measured - predicted)."""

    log: str
    n: int
    median_abs_m: float
    rms_m: float
    outlier_rate: float

    def to_dict(self) -> dict:
        """Plain dict."""
        return {"log": self.log, "n": self.n, "median_abs_m": self.median_abs_m, "rms_m": self.rms_m,
                "outlier_rate": self.outlier_rate}


def residual_stats(d: TofData, r: np.ndarray) -> tuple[ResidualStats, ...]:
    """Per-log residual statistics."""
    out = []
    for li, name in enumerate(d.log_names):
        x = r[d.log == li]
        x = np.where(np.isfinite(x), x, 10.0)
        if x.size == 0:
            continue
        out.append(ResidualStats(name, int(x.size), float(np.median(np.abs(x))), float(np.sqrt(np.mean(x * x))),
                                 float(np.mean(np.abs(x) > OUTLIER_M))))
    return tuple(out)


def robust_std(x: np.ndarray) -> float:
    """1.4826 x median absolute deviation."""
    x = np.asarray(x, float)
    return float(1.4826 * np.median(np.abs(x - np.median(x))))


def signal_threshold(signal: np.ndarray, r: np.ndarray, bins: int = 10,
                     min_count: int = 30) -> tuple[float | None, list[dict]]:
    """A minimum signal strength worth setting, or None when weak readings are no worse.

    Readings are binned by signal quantiles. A bin is *bad* when its outlier rate exceeds three
    times the overall rate plus 1 % or its robust std exceeds 1.5 times the overall one. The
    threshold is the upper edge of the run of bad bins starting from the weakest signal.
    """
    ok = np.isfinite(signal) & np.isfinite(r)
    s, x = signal[ok], r[ok]
    if s.size < bins * min_count:
        return None, []
    edges = np.unique(np.quantile(s, np.linspace(0, 1, bins + 1)))
    rate_all = float(np.mean(np.abs(x) > OUTLIER_M))
    sd_all = robust_std(x)
    table, bad = [], []
    for a, b in zip(edges[:-1], edges[1:]):
        m = (s >= a) & (s < b) if b < edges[-1] else (s >= a) & (s <= b)
        if m.sum() < min_count:
            continue
        rate, sd = float(np.mean(np.abs(x[m]) > OUTLIER_M)), robust_std(x[m])
        is_bad = rate > 3.0 * rate_all + 0.01 or sd > 1.5 * sd_all
        table.append({"signal_min": float(a), "signal_max": float(b), "n": int(m.sum()), "outlier_rate": rate,
                      "robust_std_m": sd, "bad": bool(is_bad)})
        bad.append(is_bad)
    threshold = None
    k = 0
    while k < len(bad) and bad[k]:
        threshold = table[k]["signal_max"]
        k += 1
    return threshold, table


@dataclass(frozen=True, eq=False)
class TofCalibration:
    """ToF geometry, range noise and residuals before and after the fit."""

    streams: tuple[str, ...]
    angles_deg: tuple[Estimate, ...]
    lever_x_m: tuple[Estimate, ...]
    lever_y_m: tuple[Estimate, ...]
    walls_m: tuple[Estimate, Estimate, Estimate, Estimate]
    offsets_deg: tuple[Estimate, ...]
    noise_m: tuple[Estimate, ...]
    bias_m: tuple[Estimate, ...]
    outlier_rate: tuple[Estimate, ...]
    noise_all_m: Estimate
    outlier_rate_all: float
    signal_threshold_kcps: float | None
    signal_table: tuple[dict, ...]
    before: tuple[ResidualStats, ...]
    after: tuple[ResidualStats, ...]
    loo: dict
    conditioning: str
    geometry: Geometry
    data: TofData = field(repr=False)
    residual_before: np.ndarray = field(repr=False)
    residual_after: np.ndarray = field(repr=False)

    @property
    def well_conditioned(self) -> bool:
        """True when every mounting and wall parameter is determined (finite, small std, off its bounds)."""
        return self.conditioning == "ok"

    def offset_rad(self, log_name: str) -> float | None:
        """Fitted heading offset of a log (sensors' frame relative to ground truth) [rad]."""
        if log_name in self.data.log_names:
            return float(self.geometry.offsets_rad[self.data.log_names.index(log_name)])
        return None

    def to_dict(self) -> dict:
        """JSON-ready dict."""
        per = lambda es: {s: e.to_dict() for s, e in zip(self.streams, es)}  # noqa: E731
        return {"angles_deg": per(self.angles_deg), "lever_x_m": per(self.lever_x_m), "lever_y_m": per(self.lever_y_m),
                "walls_m": dict(zip(("x_min", "x_max", "y_min", "y_max"), (e.to_dict() for e in self.walls_m))),
                "heading_offsets_deg": {e.source: e.to_dict() for e in self.offsets_deg},
                "noise_m": per(self.noise_m), "bias_m": per(self.bias_m), "outlier_rate": per(self.outlier_rate),
                "noise_all_m": self.noise_all_m.to_dict(), "outlier_rate_all": self.outlier_rate_all,
                "outlier_threshold_m": OUTLIER_M,
                "signal_threshold_kcps": self.signal_threshold_kcps,
                "signal_threshold_verdict": "none needed" if self.signal_threshold_kcps is None
                else f"reject readings below {self.signal_threshold_kcps:g} kcps",
                "signal_table": list(self.signal_table),
                "residuals_before": [s.to_dict() for s in self.before],
                "residuals_after": [s.to_dict() for s in self.after],
                "before_model": ("the mapped walls" if self.geometry.segments is not None else "walls at +-1.22 m")
                + ", sensors at the centre at nominal angles, no heading offset",
                "leave_one_log_out": self.loo, "conditioning": self.conditioning}


def _loo(d: TofData, g: Geometry, settings: TofFitSettings) -> dict:
    """Leave-one-log-out: refit without each log; fit only the held-out log's offset."""
    from scipy.optimize import least_squares

    if len(d.log_names) < 2:
        return {}
    ns = len(settings.streams)
    params, held = [], []
    for li, name in enumerate(d.log_names):
        train = d.subset(d.log != li, reindex=True)
        keep = [k for k in range(len(d.log_names)) if k != li]
        start = replace(g, offsets_rad=g.offsets_rad[keep])
        gl, _, _, _ = fit_geometry(train, settings, start)
        test = d.subset(d.log == li, reindex=True)

        def fun(o: np.ndarray) -> np.ndarray:
            r = predict(replace(gl, offsets_rad=o), test) - test.range_m
            return np.where(np.isfinite(r), r, 1.0)

        lim = math.radians(settings.offset_bound_deg)
        o0 = g.offsets_rad[li]
        res = least_squares(fun, [o0], bounds=([o0 - lim], [o0 + lim]), loss="soft_l1", f_scale=LOSS_SCALE_M)
        params.append(np.r_[np.degrees(gl.angles_rad), gl.lever_x_m, gl.lever_y_m, gl.walls])
        held.append({"log": name, "median_abs_m": float(np.median(np.abs(res.fun))),
                     "offset_deg": float(np.degrees(res.x[0]))})
    P = np.array(params)
    names = ([f"angle_deg_{s}" for s in settings.streams] + [f"lever_x_m_{s}" for s in settings.streams]
             + [f"lever_y_m_{s}" for s in settings.streams] + ["x_min_m", "x_max_m", "y_min_m", "y_max_m"])
    return {"spread_max_minus_min": dict(zip(names, np.ptp(P, axis=0).tolist())),
            "std": dict(zip(names, np.std(P, axis=0, ddof=1).tolist())),
            "held_out": held, "n_fits": len(d.log_names),
            "n_sensors": ns}


def calibrate_tof(logs: list[SensorLog], settings: TofFitSettings = TofFitSettings(), leave_one_out: bool = True,
                  ) -> TofCalibration:
    """Fit the ToF geometry to every log with ground truth and report it."""
    d = collect(logs, settings)
    ns = len(settings.streams)
    g, cov, res, lay = fit_geometry(d, settings)
    sd = np.sqrt(np.diag(cov))
    src = join_sources(d.log_names)
    r_after = d.range_m - predict(g, d)
    r_before = d.range_m - predict(nominal_geometry(len(d.log_names), settings, settings.before_half_size_m), d)

    def est(i: int | None, value: float, unit: str, scale: float = 1.0, method: str = "joint least-squares fit",
            n: int = len(d), source: str = src) -> Estimate:
        std = 0.0 if i is None else float(sd[i] * scale)
        return Estimate(float(value), std, n, source, None, unit, method,
                        at_bound=i is not None and bool(res.active_mask[i] != 0))

    angles = []
    for s in range(ns):
        if s == settings.reference_sensor:
            angles.append(est(None, math.degrees(g.angles_rad[s]), "deg", method="reference (fixed at nominal)"))
        else:
            angles.append(est(lay.ia + lay.free_angles.index(s), math.degrees(g.angles_rad[s]), "deg",
                              180.0 / math.pi))
    lx = tuple(est(lay.ilx + s, g.lever_x_m[s], "m") for s in range(ns))
    ly = tuple(est(lay.ily + s, g.lever_y_m[s], "m") for s in range(ns))
    if lay.n_walls:
        walls = tuple(est(lay.iw + k, g.walls[k], "m") for k in range(4))
    else:
        walls = tuple(est(None, g.walls[k], "m", method="the mapped arena's bounding box (walls not fitted)")
                      for k in range(4))
    offsets = tuple(est(lay.io + li, math.degrees(g.offsets_rad[li]), "deg", 180.0 / math.pi,
                        n=int(np.sum(d.log == li)), source=name) for li, name in enumerate(d.log_names))
    noise, bias, orate = [], [], []
    for s in range(ns):
        x = r_after[d.sensor == s]
        x = x[np.isfinite(x)]
        if x.size < 10:
            nan = Estimate(math.nan, math.nan, int(x.size), src, None, "m", "too few readings")
            noise.append(nan)
            bias.append(nan)
            orate.append(Estimate(math.nan, math.nan, int(x.size), src, None, "", "too few readings"))
            continue
        inl = x[np.abs(x) < OUTLIER_M]
        rs = robust_std(x)
        noise.append(Estimate(rs, 1.65 * rs / math.sqrt(2.0 * (x.size - 1)), int(x.size), src, None, "m",
                              "1.4826 x MAD of residuals after the fit"))
        bias.append(Estimate(float(np.mean(inl)), float(np.std(inl, ddof=1) / math.sqrt(inl.size)), int(inl.size),
                             src, None, "m", f"mean residual (|r| < {OUTLIER_M:g} m) after the fit"))
        p = float(np.mean(np.abs(x) > OUTLIER_M))
        orate.append(Estimate(p, math.sqrt(max(p * (1 - p), 1.0 / x.size) / x.size), int(x.size), src, None, "",
                              f"fraction |r| > {OUTLIER_M:g} m"))
    fin = r_after[np.isfinite(r_after)]
    rs_all = robust_std(fin)
    noise_all = Estimate(rs_all, 1.65 * rs_all / math.sqrt(2.0 * (fin.size - 1)), int(fin.size), src, None, "m",
                         "1.4826 x MAD of all residuals after the fit")
    thr, table = signal_threshold(d.signal, r_after)
    loo = _loo(d, g, settings) if leave_one_out else {}
    return TofCalibration(tuple(settings.streams), tuple(angles), lx, ly, walls, offsets, tuple(noise), tuple(bias),
                          tuple(orate), noise_all, float(np.mean(np.abs(fin) > OUTLIER_M)), thr, tuple(table),
                          residual_stats(d, r_before), residual_stats(d, r_after), loo,
                          _conditioning(angles, lx + ly, walls if lay.n_walls else ()), g, d, r_before, r_after)


#: Largest standard errors of a geometry worth writing to a profile.
MAX_LEVER_STD_M = 0.01
MAX_ANGLE_STD_DEG = 1.0
MAX_WALL_STD_M = 0.01


def _conditioning(angles, levers, walls) -> str:
    """``"ok"``, or why the fitted mounting geometry should not be trusted."""
    problems = []
    for kind, es, limit in (("angle", angles, MAX_ANGLE_STD_DEG), ("lever", levers, MAX_LEVER_STD_M),
                            ("wall", walls, MAX_WALL_STD_M)):
        for e in es:
            if e.at_bound:
                problems.append(f"a {kind} at its bound ({e.value:.4g} {e.unit})")
            elif not (math.isfinite(e.std) and e.std <= limit):
                problems.append(f"a {kind} undetermined (std {e.std:.3g} {e.unit})")
    if not problems:
        return "ok"
    return "ill-conditioned: " + "; ".join(dict.fromkeys(problems)) + " (needs logs that turn)"
