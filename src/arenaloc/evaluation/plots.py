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
from .metrics import glitch_rows, position_error_m, wrap_deg  # noqa: E402

REASON_COLOURS = {
    "chi2 gate": "tab:red", "innovation cap": "tab:purple", "turning": "tab:orange",
    "oblique wall": "tab:brown", "range limits": "tab:pink", "low signal": "tab:olive",
    "status": "tab:gray", "no wall hit": "black", "non-finite": "tab:cyan", "disabled": "0.7",
}


def trajectory(log: SensorLog, est: Estimate, walls: np.ndarray, ellipse_every_s: float = 2.0) -> plt.Figure:
    """Estimated and true trajectory over the arena walls, with 2-sigma position ellipses."""
    fig, ax = plt.subplots(figsize=(6.5, 6.5))
    for w in walls:
        ax.plot([w[0], w[2]], [w[1], w[3]], color="0.2", lw=3, solid_capstyle="butt")
    gt = log.ground_truth
    if gt is not None:
        ok = gt.valid_position()
        ax.plot(gt.position_m[ok, 0], gt.position_m[ok, 1], color="tab:green", lw=1.5, label="ground truth")
    ax.plot(est.X[:, X], est.X[:, Y], color="tab:blue", lw=1.0, label="estimate")
    if est.P is not None and est.P.ndim == 3:
        step = max(1, int(round(ellipse_every_s / max(np.median(np.diff(est.t_s)), 1e-6))))
        for i in range(0, est.t_s.size, step):
            cov = est.P[i][np.ix_([X, Y], [X, Y])]
            vals, vecs = np.linalg.eigh(cov)
            angle = np.degrees(np.arctan2(vecs[1, 1], vecs[0, 1]))
            # Drawn 10x larger: a 1 cm ellipse would be invisible at arena scale.
            e = Ellipse((est.X[i, X], est.X[i, Y]), 2 * 2 * 10 * np.sqrt(vals[1]), 2 * 2 * 10 * np.sqrt(vals[0]),
                        angle=angle, fill=False, color="tab:blue", alpha=0.6, lw=0.8)
            ax.add_patch(e)
        ax.plot([], [], color="tab:blue", alpha=0.6, lw=0.8, label="2-sigma ellipse (x10)")
    ax.plot(est.X[0, X], est.X[0, Y], "o", color="tab:blue", ms=5)
    ax.set_aspect("equal")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.set_title(f"{log.name}: trajectory")
    ax.legend(loc="upper right", fontsize=8)
    ax.grid(alpha=0.3)
    fig.tight_layout()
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
        ax.set_ylabel(f"tof{s + 1} range [m]")
        ax.grid(alpha=0.3)
        ax.legend(loc="upper right", fontsize=7, ncol=2)
    axes[-1, 0].set_xlabel("time [s] ")
    axes[0, 0].set_title(f"{log.name}: ToF readings against the ray cast from the estimate")
    fig.tight_layout()
    return fig


def innovations(log: SensorLog, est: Estimate, n_sensors: int) -> plt.Figure:
    """NIS of the accepted ToF and accelerometer updates over time, with the 95% bound."""
    from .metrics import CHI2_95_1DOF

    d = est.diagnostics
    t0 = est.t_s[0]
    fig, axes = plt.subplots(2, 1, figsize=(10, 5.5), sharex=True)
    ok = d["reason"] == 0
    for s in range(n_sensors):
        m = ok & (d["kind"] == TOF) & (d["sensor"] == s) & np.isfinite(d["S"])
        nis = (d["z"][m] - d["h"][m]) ** 2 / d["S"][m]
        axes[0].semilogy(est.row_time(d["t_s"][m]) - t0, np.maximum(nis, 1e-4), ".", ms=2.5, label=f"tof{s + 1}")
    m = ok & (d["kind"] == ACCEL) & np.isfinite(d["S"])
    nis = (d["z"][m] - d["h"][m]) ** 2 / d["S"][m]
    axes[1].semilogy(est.row_time(d["t_s"][m]) - t0, np.maximum(nis, 1e-4), ".", ms=1, color="tab:gray", label="accelerometer")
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
    rows += [(f"tof{s + 1}", (d["kind"] == TOF) & (d["sensor"] == s)) for s in range(n_sensors)]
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
