"""Figures of one run (matplotlib, headless). Each function returns a matplotlib Figure.

This module is the only part of evaluation that imports matplotlib; the report imports it
lazily, so nothing else pays for it.
"""

from __future__ import annotations

import matplotlib

matplotlib.use("Agg")

import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib.patches import Ellipse  # noqa: E402

from ..estimator.batch import Estimate  # noqa: E402
from ..estimator.state import ACCEL, GYRO, REASON_NAMES, STILL, TOF, X, Y, YAW  # noqa: E402
from ..log import SensorLog  # noqa: E402
from ..angles import wrap_deg  # noqa: E402
from .metrics import glitch_rows, position_error_m, sensor_name  # noqa: E402

REASON_COLOURS = {
    "chi2 gate": "tab:red", "innovation cap": "tab:purple", "turning": "tab:orange",
    "oblique wall": "tab:brown", "range limits": "tab:pink", "low signal": "tab:olive",
    "status": "tab:gray", "no wall hit": "black", "non-finite": "tab:cyan", "disabled": "0.7",
}


def _time_marks(ax, t: np.ndarray, x: np.ndarray, y: np.ndarray, every_s: float, label_every: int = 1) -> None:  # noqa: ANN001
    """A dot every ``every_s`` seconds along the path, every ``label_every``-th one labelled with its time."""
    marks = np.arange(0.0, t[-1] + 1e-9, every_s)
    idx = np.searchsorted(t, marks)
    idx = idx[idx < t.size]
    ax.plot(x[idx], y[idx], "o", ms=3, color="k", zorder=4)
    for k, i in enumerate(idx):
        if k % label_every == 0 and np.isfinite(x[i]) and np.isfinite(y[i]):
            ax.annotate(f"{t[i]:.0f} s", (x[i], y[i]), xytext=(3, 3), textcoords="offset points", fontsize=7,
                        color="0.15", zorder=5)


def _coloured_path(ax, x: np.ndarray, y: np.ndarray, c: np.ndarray, norm, cmap: str = "viridis"):  # noqa: ANN001, ANN202
    """The path ``(x, y)`` as segments coloured by ``c`` (evo's APE map plot); returns the collection."""
    from matplotlib.collections import LineCollection

    pts = np.column_stack([x, y])
    seg = np.stack([pts[:-1], pts[1:]], axis=1)
    ok = np.all(np.isfinite(seg), axis=(1, 2)) & np.isfinite(c[:-1])
    lc = LineCollection(seg[ok], cmap=cmap, norm=norm, lw=1.8, zorder=3)
    lc.set_array(c[:-1][ok])
    ax.add_collection(lc)
    return lc


def worst_window(t: np.ndarray, err: np.ndarray, half_width_s: float = 3.0) -> np.ndarray:
    """Rows within ``half_width_s`` of the row with the largest finite ``err`` (all rows if none is finite)."""
    if not np.isfinite(err).any():
        return np.ones(t.size, bool)
    k = int(np.nanargmax(err))
    return np.abs(t - t[k]) <= half_width_s


def trajectory(log: SensorLog, est: Estimate, walls: np.ndarray, mark_every_s: float = 10.0,
               smoothed: Estimate | None = None) -> plt.Figure:
    """Left: the estimate over the arena, coloured by its position error against ground truth (as
    evo's APE map plot), with time marks. Right: zoomed on the worst few seconds, at true scale,
    with ground truth, time marks each second and the filter's 2-sigma position ellipses.

    Without ground truth the colour is the filter's own 2-sigma position uncertainty (and the zoom
    is on its largest), or time when no covariance was kept. A ``smoothed`` estimate (``run
    --smooth``) is drawn over both as a plain line.
    """
    from matplotlib.colors import Normalize

    t = est.t_s - est.t_s[0]
    x, y = est.X[:, X], est.X[:, Y]
    gt = log.ground_truth
    cov = est.P is not None and est.P.ndim == 3
    if gt is not None:
        c, what = position_error_m(est.X, gt), "position error [m]"
    elif est.P is not None:
        var = np.einsum("nii->ni", est.P) if est.P.ndim == 3 else est.P
        c, what = 2 * np.sqrt(var[:, X] + var[:, Y]), "2-sigma position uncertainty [m] (no ground truth)"
    else:
        c, what = t, "time [s] (no ground truth)"
    finite = c[np.isfinite(c)]
    norm = Normalize(0.0, float(np.percentile(finite, 99.5)) if finite.size else 1.0)
    fig, (ax, zoom) = plt.subplots(1, 2, figsize=(12.5, 5.6), layout="constrained")
    for w in walls:
        ax.plot([w[0], w[2]], [w[1], w[3]], color="0.2", lw=3, solid_capstyle="butt")
    if gt is not None:
        ok = gt.valid_position()
        for a in (ax, zoom):
            a.plot(gt.position_m[ok, 0], gt.position_m[ok, 1], color="0.55", lw=0.9, ls="--", label="ground truth",
                   zorder=2)
    lc = _coloured_path(ax, x, y, c, norm)
    _time_marks(ax, t, x, y, mark_every_s)
    ax.plot(x[0], y[0], "s", color="k", ms=6, label="start", zorder=5)
    win = worst_window(t, c if gt is not None or est.P is not None else np.zeros_like(t))
    xs, ys = x[win], y[win]
    if gt is not None:
        xs = np.concatenate([xs, gt.position_m[win, 0]])
        ys = np.concatenate([ys, gt.position_m[win, 1]])
    ok = np.isfinite(xs) & np.isfinite(ys)
    cx, cy = (0.5 * (xs[ok].min() + xs[ok].max()), 0.5 * (ys[ok].min() + ys[ok].max())) if ok.any() else (0.0, 0.0)
    half = 0.6 * max(np.ptp(xs[ok]) if ok.any() else 0.1, np.ptp(ys[ok]) if ok.any() else 0.1, 0.05)
    ax.add_patch(plt.Rectangle((cx - half, cy - half), 2 * half, 2 * half, fill=False, ls=":", color="tab:red",
                               lw=1.2, zorder=6, label="zoomed region (right)"))
    for w in walls:
        zoom.plot([w[0], w[2]], [w[1], w[3]], color="0.2", lw=3, solid_capstyle="butt")
    _coloured_path(zoom, x, y, c, norm)
    if cov:
        step = max(1, int(round(0.5 / max(np.median(np.diff(est.t_s)), 1e-6))))
        for i in np.flatnonzero(win)[::step]:
            vals, vecs = np.linalg.eigh(est.P[i][np.ix_([X, Y], [X, Y])])
            angle = np.degrees(np.arctan2(vecs[1, 1], vecs[0, 1]))
            zoom.add_patch(Ellipse((x[i], y[i]), 2 * 2 * np.sqrt(max(vals[1], 0.0)), 2 * 2 * np.sqrt(max(vals[0], 0.0)),
                                   angle=angle, fill=False, color="tab:blue", alpha=0.7, lw=0.8, zorder=4))
        zoom.plot([], [], color="tab:blue", alpha=0.7, lw=0.8, label="2-sigma ellipse (true scale)")
    if smoothed is not None:
        for a in (ax, zoom):
            a.plot(smoothed.X[:, X], smoothed.X[:, Y], color="tab:orange", lw=0.9, label="smoothed (RTS)", zorder=3.5)
    sel = np.flatnonzero(win)
    _time_marks(zoom, t[sel], x[sel], y[sel], 1.0)
    zoom.set_xlim(cx - half, cx + half)
    zoom.set_ylim(cy - half, cy + half)
    zoom.set_title(f"worst {t[sel[0]]:.0f}-{t[sel[-1]]:.0f} s, zoomed ({2 * half * 100:.0f} cm across)", fontsize=10)
    for a in (ax, zoom):
        a.set_aspect("equal")
        a.set_xlabel("x [m]")
        a.grid(alpha=0.3)
        a.legend(loc="upper right", fontsize=7)
    ax.set_ylabel("y [m]")
    ax.set_title(f"{log.name}: trajectory coloured by {what.split(' [')[0]}", fontsize=10)
    ax.autoscale_view()
    fig.colorbar(lc, ax=[ax, zoom], shrink=0.9, label=what)
    return fig


def errors(log: SensorLog, est: Estimate) -> plt.Figure:
    """x, y and yaw error over time with the filter's own 2-sigma band; glitch rows marked."""
    gt = log.ground_truth
    t = est.t_s - est.t_s[0]
    fig, axes = plt.subplots(4, 1, figsize=(10, 8.5), sharex=True)
    err = [est.X[:, X] - gt.position_m[:, 0], est.X[:, Y] - gt.position_m[:, 1],
           wrap_deg(np.degrees(est.X[:, YAW] - gt.yaw_rad()))]
    full = est.P is not None
    var = (np.einsum("nii->ni", est.P) if est.P.ndim == 3 else est.P) if full else None
    for ax, e, idx, label, scale in zip(axes[:3], err, (X, Y, YAW), ("x error [m]", "y error [m]", "yaw error [deg]"),
                                        (1.0, 1.0, np.degrees(1.0))):
        if var is not None:
            s = 2 * np.sqrt(var[:, idx]) * scale
            ax.fill_between(t, -s, s, color="tab:blue", alpha=0.15, lw=0, label="+-2 sigma (filter)")
        ax.plot(t, e, color="tab:blue", lw=0.8, label="error")
        ax.axhline(0, color="0.5", lw=0.5)
        ax.set_ylabel(label)
        ax.grid(alpha=0.3)
    pe = position_error_m(est.X, gt)
    axes[3].plot(t, pe, color="tab:red", lw=0.8, label="position error")
    g = glitch_rows(gt)
    if g.any():
        axes[3].plot(t[g], pe[g], ".", color="k", ms=2, label="ground-truth glitch rows")
    axes[3].set_ylabel("|position error| [m]")
    axes[3].set_xlabel("time [s]")
    axes[3].grid(alpha=0.3)
    for ax in axes:
        ax.legend(loc="upper right", fontsize=7)
    axes[0].set_title(f"{log.name}: errors against ground truth")
    fig.tight_layout()
    return fig


def tof_ranges(log: SensorLog, est: Estimate, n_sensors: int) -> plt.Figure:
    """Each ToF sensor's measured range and its prediction; rejected readings marked by reason."""
    d = est.diagnostics
    fig, axes = plt.subplots(n_sensors, 1, figsize=(10, 2.6 * n_sensors), sharex=True, squeeze=False)
    t0 = est.t_s[0]
    for s, ax in enumerate(axes[:, 0]):
        m = (d["kind"] == TOF) & (d["sensor"] == s)
        t, z, h, r = est.row_time(d["t_s"][m]) - t0, d["z"][m], d["h"][m], d["reason"][m]
        ax.plot(t, z, ".", color="tab:blue", ms=2.5, label="measured")
        ax.plot(t, h, "-", color="tab:green", lw=0.7, label="predicted from estimate")
        for code in np.unique(r[r != 0]):
            name = REASON_NAMES[code]
            k = r == code
            ax.plot(t[k], z[k], "x", color=REASON_COLOURS.get(name, "k"), ms=5, label=f"rejected: {name}")
        ax.set_ylabel(f"{sensor_name(TOF, s, est.tof_names)} range [m]")
        ax.grid(alpha=0.3)
        ax.legend(loc="upper right", fontsize=7, ncol=2)
    axes[-1, 0].set_xlabel("time [s] ")
    axes[0, 0].set_title(f"{log.name}: ToF readings against the ray cast from the estimate")
    fig.tight_layout()
    return fig


def _moving_mean(t: np.ndarray, v: np.ndarray, window_s: float) -> np.ndarray:
    """Mean of ``v`` over the trailing ``window_s`` seconds at each sample (``t`` sorted)."""
    c = np.concatenate([[0.0], np.cumsum(v)])
    lo = np.searchsorted(t, t - window_s, side="left")
    hi = np.arange(1, t.size + 1)
    return (c[hi] - c[lo]) / np.maximum(hi - lo, 1)


def innovations(log: SensorLog, est: Estimate, n_sensors: int) -> plt.Figure:
    """NIS of the accepted ToF and accelerometer updates over time, with the 95% bound.

    Each NIS is drawn as it is (no floor: an innovation of exactly zero has no place on a log
    axis and is left out, rather than piled on a clipping line); the y axis starts at the
    1st percentile. The accelerometer's dense cloud also gets its 2-second moving mean, which is
    1 for a consistent model.
    """
    from .metrics import CHI2_95_1DOF

    d = est.diagnostics
    t0 = est.t_s[0]
    fig, axes = plt.subplots(2, 1, figsize=(10, 5.5), sharex=True)
    ok = d["reason"] == 0
    for ax, series in ((axes[0], [(sensor_name(TOF, s, est.tof_names), ok & (d["kind"] == TOF) & (d["sensor"] == s), 2.5, None)
                                  for s in range(n_sensors)]),
                       (axes[1], [("accelerometer", ok & (d["kind"] == ACCEL), 1, "tab:gray")])):
        low = []
        for name, m, ms, colour in series:
            m = m & np.isfinite(d["S"]) & (d["S"] > 0)
            nis = (d["z"][m] - d["h"][m]) ** 2 / d["S"][m]
            tt = est.row_time(d["t_s"][m]) - t0
            pos = nis > 0
            ax.semilogy(tt[pos], nis[pos], ".", ms=ms, color=colour, label=name)
            if pos.any():
                low.append(np.percentile(nis[pos], 1))
            if colour is not None and nis.size:
                order = np.argsort(tt, kind="stable")
                ax.semilogy(tt[order], _moving_mean(tt[order], nis[order], 2.0), "-", color="k", lw=1.0,
                            label="2 s moving mean")
        if low:
            ax.set_ylim(bottom=min(low))
    for ax in axes:
        ax.axhline(CHI2_95_1DOF, color="tab:red", lw=0.8, label="95% bound")
        ax.set_ylabel("NIS")
        ax.grid(alpha=0.3)
        ax.legend(loc="upper right", fontsize=7, ncol=4)
    axes[1].set_xlabel("time [s] ")
    axes[0].set_title(f"{log.name}: normalised innovation squared of accepted updates")
    fig.tight_layout()
    return fig


def sensor_usage(log: SensorLog, est: Estimate, n_sensors: int) -> plt.Figure:
    """Where the filter used which sensor: one row per sensor, accepted and rejected readings."""
    d = est.diagnostics
    t0 = est.t_s[0]
    rows = [("gyro", (d["kind"] == GYRO)), ("accel", (d["kind"] == ACCEL) & (d["sensor"] == 0)),
            ("still (ZUPT)", d["kind"] == STILL)]
    rows += [(sensor_name(TOF, s, est.tof_names), (d["kind"] == TOF) & (d["sensor"] == s)) for s in range(n_sensors)]
    fig, ax = plt.subplots(figsize=(10, 0.45 * len(rows) + 1.2))
    for k, (name, m) in enumerate(rows):
        acc = m & (d["reason"] == 0)
        rej = m & (d["reason"] != 0)
        ax.plot(est.row_time(d["t_s"][acc]) - t0, np.full(acc.sum(), k), "|", color="tab:green", ms=8)
        ax.plot(est.row_time(d["t_s"][rej]) - t0, np.full(rej.sum(), k), "|", color="tab:red", ms=8)
    ax.set_yticks(range(len(rows)), [r[0] for r in rows])
    ax.set_xlabel("time [s] ")
    ax.set_title(f"{log.name}: readings used (green) and rejected (red)")
    ax.grid(alpha=0.3, axis="x")
    fig.tight_layout()
    return fig
