"""Magnetometer: 2D hard/soft-iron ellipse fit on a rotation log, the heading it yields, a verdict.

Turning on the spot, the horizontal field traces an ellipse (hard iron: its centre; soft iron:
its shape). A direct least-squares ellipse fit (Fitzgibbon, Pilu & Fisher 1999, in the
numerically stable form of Halir & Flusser 1998) gives centre ``c`` and shape ``Q``, and the
correction ``v = W (m - c)`` with ``W = r * sqrtm(Q)`` maps the ellipse onto a circle of radius
``r`` (the ellipse's geometric-mean semi-axis, so ``v`` stays in tesla). ``atan2(v_y, v_x)``
is then a heading; ``W`` gets a reflection when that heading turns against the robot (a fixed
field seen from a turning body turns the other way). This is exactly what the estimator applies
(:class:`arenaloc.config.MagConfig`: ``soft_iron @ (m[x_axis, y_axis] - hard_iron)``).

The heading is judged against ground truth: the standard deviation of the wrapped error after
removing its mean, in the fitting log and in every other log with ground truth (each with its
own mean removed). The magnetometer is *usable* only if every one is below the threshold.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..angles import wrap_rad
from ..log import SensorLog
from .common import Estimate, circular_mean, truth

#: Heading error std [deg] above which the magnetometer is not worth fusing.
USABLE_STD_DEG = 10.0


@dataclass(frozen=True, eq=False)
class MagCalibration:
    """Ellipse fit, heading quality, verdict."""

    x_axis: int
    y_axis: int
    hard_iron_T: tuple[Estimate, Estimate]
    soft_iron: tuple[float, float, float, float]
    radius_T: float
    radius_scatter: float
    heading_offset: Estimate
    heading_std: Estimate
    heading_std_by_log: tuple[Estimate, ...]
    usable: bool
    threshold_deg: float
    verdict: str

    def config_values(self) -> dict:
        """The ``[mag]`` keys (enabled only if usable)."""
        noise = math.radians(max(self.heading_std.value, 1.0)) if math.isfinite(self.heading_std.value) else 0.5
        return {"enabled": bool(self.usable), "x_axis": int(self.x_axis), "y_axis": int(self.y_axis),
                "hard_iron_T": (float(self.hard_iron_T[0].value), float(self.hard_iron_T[1].value)),
                "soft_iron": tuple(float(v) for v in self.soft_iron),
                "heading_offset_rad": float(math.radians(self.heading_offset.value))
                if math.isfinite(self.heading_offset.value) else 0.0,
                "noise_rad": float(noise)}

    def to_dict(self) -> dict:
        """JSON-ready dict."""
        return {"x_axis": self.x_axis, "y_axis": self.y_axis,
                "hard_iron_T": [e.to_dict() for e in self.hard_iron_T], "soft_iron": list(self.soft_iron),
                "radius_T": self.radius_T, "radius_scatter": self.radius_scatter,
                "heading_offset_deg": self.heading_offset.to_dict(), "heading_std_deg": self.heading_std.to_dict(),
                "heading_std_deg_by_log": [e.to_dict() for e in self.heading_std_by_log],
                "usable": self.usable, "threshold_deg": self.threshold_deg, "verdict": self.verdict}


def fit_ellipse(x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """Direct least-squares ellipse fit: conic ``[A, B, C, D, E, F]`` of ``Ax^2+Bxy+Cy^2+Dx+Ey+F=0``."""
    x = np.asarray(x, float)
    y = np.asarray(y, float)
    mx, my = x.mean(), y.mean()
    s = max(x.std(), y.std())
    if not s > 0:
        raise ValueError("degenerate data for an ellipse fit")
    u, w = (x - mx) / s, (y - my) / s
    D1 = np.column_stack([u * u, u * w, w * w])
    D2 = np.column_stack([u, w, np.ones_like(u)])
    S1, S2, S3 = D1.T @ D1, D1.T @ D2, D2.T @ D2
    T = -np.linalg.solve(S3, S2.T)
    M = S1 + S2 @ T
    M = np.array([M[2] / 2.0, -M[1], M[0] / 2.0])
    vals, vecs = np.linalg.eig(M)
    vecs = np.real(vecs)
    cond = 4.0 * vecs[0] * vecs[2] - vecs[1] ** 2
    k = np.flatnonzero(cond > 0)
    if k.size == 0:
        raise ValueError("no ellipse fits the data")
    a1 = vecs[:, k[0]]
    a2 = T @ a1
    A, B, C, D, E, F = np.r_[a1, a2]
    # Undo the normalisation u = (x - mx)/s, w = (y - my)/s.
    A2, B2, C2 = A / s**2, B / s**2, C / s**2
    D2_ = D / s - 2 * A2 * mx - B2 * my
    E2 = E / s - 2 * C2 * my - B2 * mx
    F2 = F + A2 * mx**2 + B2 * mx * my + C2 * my**2 - D / s * mx - E / s * my
    return np.array([A2, B2, C2, D2_, E2, F2])


def ellipse_correction(conic: np.ndarray) -> tuple[np.ndarray, np.ndarray, float]:
    """Centre ``c``, matrix ``W`` and radius ``r`` with ``|W (p - c)| = r`` on the ellipse."""
    A, B, C, D, E, F = conic
    Q = np.array([[A, B / 2.0], [B / 2.0, C]])
    c = np.linalg.solve(2.0 * Q, [-D, -E])
    k = -(F + 0.5 * (D * c[0] + E * c[1]))
    Qn = Q / k
    vals, U = np.linalg.eigh(Qn)
    if np.any(vals <= 0):
        raise ValueError("fitted conic is not an ellipse")
    r = float(1.0 / math.sqrt(math.sqrt(vals[0] * vals[1])))
    W = r * (U @ np.diag(np.sqrt(vals)) @ U.T)
    return c, W, r


def heading(m: np.ndarray, x_axis: int, y_axis: int, c: np.ndarray, W: np.ndarray) -> np.ndarray:
    """Heading [rad] of magnetometer readings after correction."""
    v = (m[:, [x_axis, y_axis]] - c) @ W.T
    return np.arctan2(v[:, 1], v[:, 0])


def _mag_vs_truth(log: SensorLog, offset_rad: float = 0.0) -> tuple[np.ndarray, np.ndarray] | None:
    """Magnetometer readings with ground truth, and the sensors' heading there (GT yaw + offset)."""
    tr = truth(log)
    s = log.stream("mag")
    if tr is None or s is None:
        return None
    t, m = s.readings()
    tp = log.physical_time(t)
    ok = tr.valid_at(tp) & np.all(np.isfinite(m), axis=1) & np.any(m != 0, axis=1)
    if ok.sum() < 20:
        return None
    return m[ok], tr.at(tp[ok])[2] + offset_rad


def heading_error_std(log: SensorLog, x_axis: int, y_axis: int, c: np.ndarray, W: np.ndarray) -> Estimate | None:
    """Std [deg] of the wrapped heading error in one log, after removing that log's mean error."""
    d = _mag_vs_truth(log)
    if d is None:
        return None
    m, yaw = d
    e = wrap_rad(heading(m, x_axis, y_axis, c, W) - yaw)
    e = wrap_rad(e - circular_mean(e))
    sd = float(np.degrees(np.std(e, ddof=1)))
    return Estimate(sd, sd / math.sqrt(2.0 * (e.size - 1)), int(e.size), log.name, None, "deg",
                    "std of wrapped heading error after removing its mean")


def calibrate_mag(rotation_log: SensorLog, other_logs: list[SensorLog] = (), frame_offset_rad: float = 0.0,
                  threshold_deg: float = USABLE_STD_DEG, bootstrap: int = 40, seed: int = 0) -> MagCalibration:
    """Fit the ellipse on ``rotation_log`` and judge the heading on it and on ``other_logs``.

    ``frame_offset_rad`` is the yaw of the sensors' frame relative to the ground-truth frame in
    ``rotation_log`` (from the ToF geometry fit), so that ``heading_offset`` relates the
    magnetometer to the sensors' heading in the arena frame, as the estimator needs it.
    """
    s = rotation_log.stream("mag")
    if s is None:
        raise ValueError(f"{rotation_log.name}: no magnetometer stream")
    t, m = s.readings()
    ok = np.all(np.isfinite(m), axis=1) & np.any(m != 0, axis=1)
    m = m[ok]
    var = m.var(axis=0)
    x_axis, y_axis = (int(k) for k in sorted(np.argsort(var)[-2:]))
    conic = fit_ellipse(m[:, x_axis], m[:, y_axis])
    c, W, r = ellipse_correction(conic)
    rad = np.linalg.norm((m[:, [x_axis, y_axis]] - c) @ W.T, axis=1)
    scatter = float(np.std(rad / r))
    rng = np.random.default_rng(seed)
    cs = []
    for _ in range(bootstrap):
        k = rng.integers(0, m.shape[0], m.shape[0])
        try:
            cs.append(ellipse_correction(fit_ellipse(m[k, x_axis], m[k, y_axis]))[0])
        except (ValueError, np.linalg.LinAlgError):
            continue
    csd = np.std(cs, axis=0, ddof=1) if len(cs) > 2 else np.full(2, math.nan)
    hard = tuple(Estimate(float(c[i]), float(csd[i]), int(m.shape[0]), rotation_log.name, None, "T",
                          "direct least-squares ellipse centre (bootstrap std)") for i in range(2))

    d = _mag_vs_truth(rotation_log, frame_offset_rad)
    if d is None:
        nan = Estimate(math.nan, math.nan, 0, rotation_log.name, None, "deg", "no ground truth to judge against")
        return MagCalibration(x_axis, y_axis, hard, tuple(W.ravel()), r, scatter, nan, nan, (), False,
                              threshold_deg, "not usable: no ground truth to verify the heading")
    mm, yaw = d
    h = heading(mm, x_axis, y_axis, c, W)
    if np.corrcoef(np.unwrap(h), yaw)[0, 1] < 0:
        W = np.diag([1.0, -1.0]) @ W
        h = heading(mm, x_axis, y_axis, c, W)
    e = wrap_rad(h - yaw)
    off = circular_mean(e)
    e = wrap_rad(e - off)
    n = int(e.size)
    circ_se = math.degrees(float(np.std(e, ddof=1)) / math.sqrt(n))
    offset = Estimate(math.degrees(off), circ_se, n, rotation_log.name, None, "deg",
                      "circular mean of heading - (ground-truth yaw + sensor frame offset)")
    sd = float(np.degrees(np.std(e, ddof=1)))
    std_in = Estimate(sd, sd / math.sqrt(2.0 * (n - 1)), n, rotation_log.name, None, "deg",
                      "std of wrapped heading error after removing its mean (fitting log)")
    by_log = [std_in]
    for log in other_logs:
        if log is rotation_log:
            continue
        est = heading_error_std(log, x_axis, y_axis, c, W)
        if est is not None:
            by_log.append(est)
    worst = max(by_log, key=lambda e: e.value)
    usable = bool(worst.value < threshold_deg)
    verdict = (f"{'usable' if usable else 'not usable'}: heading error std {std_in.value:.1f} deg"
               f" in {rotation_log.name}"
               + (f", up to {worst.value:.1f} deg ({worst.source})" if len(by_log) > 1 else "")
               + f"; threshold {threshold_deg:g} deg")
    return MagCalibration(x_axis, y_axis, hard, tuple(float(v) for v in W.ravel()), r, scatter, offset, std_in,
                          tuple(by_log), usable, threshold_deg, verdict)
