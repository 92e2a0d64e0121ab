"""Calibration report: PNG plots and a self-contained ``index.html`` (plots embedded as base64).

Uses matplotlib's object-oriented API with the Agg canvas (no pyplot, no global backend), and
is imported only by whoever asks for a report. The page and the figures carry arenaloc's marks
(:mod:`arenaloc.io.own`): a later report replaces them, never someone's files of those names
(:func:`report_files`).
"""

from __future__ import annotations

import base64
import html
import math
from pathlib import Path

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from ..angles import wrap_rad
from ..io.own import GENERATOR_META, PNG_SOFTWARE, REPORT_FIGURE, REPORT_PAGE, OutputKind
from ..log import SensorLog
from .common import Estimate
from .core import Calibration
from .stillness import detect_stationary

_COLORS = ("tab:blue", "tab:orange", "tab:green", "tab:red", "tab:purple")


def _figure(w: float = 8.0, h: float = 4.5) -> Figure:
    fig = Figure(figsize=(w, h), dpi=100, layout="constrained")
    FigureCanvasAgg(fig)
    return fig


def _save(fig: Figure, path: Path) -> Path:
    from ..io.atomic import write_atomic

    return write_atomic(path, lambda tmp: fig.savefig(tmp, metadata={"Software": PNG_SOFTWARE}), REPORT_FIGURE)


def plot_allan(cal: Calibration, path: Path) -> Path | None:
    """Gyro Allan deviation with the angle-random-walk line and the bias-instability floor."""
    if cal.gyro is None or cal.gyro.allan is None:
        return None
    a = cal.gyro.allan
    fig = _figure(7, 4.5)
    ax = fig.add_subplot()
    ax.errorbar(a.tau_s, a.adev, yerr=a.adev_err, fmt="o-", ms=3, lw=1, label="overlapping Allan deviation")
    t = np.array([a.tau_s[0], a.tau_s[-1]])
    ax.loglog(t, a.arw.value / np.sqrt(t), "--", color="gray",
              label=f"ARW {a.arw.value:.3g} rad/sqrt(s) (slope -1/2)")
    ax.axhline(a.bias_instability.value * 0.664, color="tab:red", ls=":",
               label=f"bias instability {a.bias_instability.value:.3g} rad/s"
                     + ("" if a.bias_instability_reached else " (upper bound)"))
    ax.set_xscale("log")
    ax.set_yscale("log")
    ax.set_xlabel("cluster time tau [s]")
    ax.set_ylabel("Allan deviation [rad/s]")
    ax.set_title(f"Gyro yaw axis, {a.source} {a.segment[0]:.1f}-{a.segment[1]:.1f} s" if a.segment else "Gyro")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=8)
    return _save(fig, path)


def plot_stillness(cal: Calibration, logs: list[SensorLog], path: Path) -> Path | None:
    """Gyro yaw axis and accelerometer norm of every log, stationary segments shaded."""
    logs = [log for log in logs if log.stream("gyro") is not None]
    if not logs:
        return None
    axis = cal.gyro.axis.axis if cal.gyro is not None else 0
    fig = _figure(9, 1.8 * len(logs) + 0.6)
    axes = fig.subplots(len(logs), 1, squeeze=False)[:, 0]
    for ax, log in zip(axes, logs):
        t, g = log.stream("gyro").readings()
        ax.plot(t, g[:, axis], lw=0.6, color="tab:blue", label=f"gyro column {axis} [rad/s]")
        ax.set_ylabel(log.name, fontsize=8)
        a = log.stream("accel")
        if a is not None:
            ta, va = a.readings()
            ax2 = ax.twinx()
            nrm = np.linalg.norm(va, axis=1)
            ax2.plot(ta, nrm - np.median(nrm), lw=0.5, color="tab:orange", alpha=0.7)
            ax2.set_ylabel("|a| - median [m/s^2]", fontsize=7, color="tab:orange")
            ax2.tick_params(labelsize=7)
        segments = cal.stationary[log.name] if log.name in cal.stationary else detect_stationary(log)
        for lo, hi in segments:
            ax.axvspan(lo, hi, color="tab:green", alpha=0.2)
        ax.tick_params(labelsize=7)
    axes[-1].set_xlabel("row time [s] (green: stationary segments)")
    return _save(fig, path)


def plot_mag(cal: Calibration, logs: list[SensorLog], path: Path) -> Path | None:
    """Magnetometer horizontal field before (with the fitted ellipse) and after correction."""
    m = cal.mag
    if m is None:
        return None
    log = next((lg for lg in logs if lg.name == m.hard_iron_T[0].source), None)
    if log is None or log.stream("mag") is None:
        return None
    _, v = log.stream("mag").readings()
    v = v[np.all(np.isfinite(v), axis=1) & np.any(v != 0, axis=1)]
    c = np.array([m.hard_iron_T[0].value, m.hard_iron_T[1].value])
    W = np.array(m.soft_iron).reshape(2, 2)
    fig = _figure(10, 4.5)
    a1, a2 = fig.subplots(1, 2)
    p = v[:, [m.x_axis, m.y_axis]] * 1e6
    a1.plot(p[:, 0], p[:, 1], ".", ms=1.5, alpha=0.5)
    th = np.linspace(0, 2 * np.pi, 400)
    circ = np.column_stack([np.cos(th), np.sin(th)]) * m.radius_T
    ell = circ @ np.linalg.inv(W).T + c
    a1.plot(ell[:, 0] * 1e6, ell[:, 1] * 1e6, "r-", lw=1.2, label="fitted ellipse")
    a1.plot(c[0] * 1e6, c[1] * 1e6, "r+", ms=10)
    a1.set_title(f"raw, columns {m.x_axis}/{m.y_axis} ({log.name})")
    a1.set_xlabel("uT")
    a1.set_ylabel("uT")
    a1.set_aspect("equal", "datalim")
    a1.legend(fontsize=8)
    q = (v[:, [m.x_axis, m.y_axis]] - c) @ W.T * 1e6
    a2.plot(q[:, 0], q[:, 1], ".", ms=1.5, alpha=0.5)
    a2.plot(circ[:, 0] * 1e6, circ[:, 1] * 1e6, "r-", lw=1.2)
    a2.set_aspect("equal", "datalim")
    a2.set_title(f"corrected: heading std {m.heading_std.value:.1f} deg ({'usable' if m.usable else 'not usable'})")
    a2.set_xlabel("uT")
    return _save(fig, path)


def plot_tof(cal: Calibration, path: Path) -> Path | None:
    """ToF residuals against measured range and against heading, before and after the fit."""
    t = cal.tof
    if t is None:
        return None
    d = t.data
    fig = _figure(11, 7)
    axes = fig.subplots(2, 2, sharey=True)
    heading_deg = np.degrees(wrap_rad(d.yaw))
    for row, (r, label) in enumerate(((t.residual_before, "before (nominal)"), (t.residual_after, "after (fitted)"))):
        for s, name in enumerate(t.streams):
            m = (d.sensor == s) & np.isfinite(r)
            axes[row, 0].plot(d.range_m[m], r[m] * 100, ".", ms=1.2, alpha=0.4, color=_COLORS[s % 5], label=name)
            axes[row, 1].plot(heading_deg[m], r[m] * 100, ".", ms=1.2, alpha=0.4, color=_COLORS[s % 5])
        med = np.median(np.abs(r[np.isfinite(r)])) * 100
        axes[row, 0].set_ylabel(f"{label}\nresidual [cm] (median |r| {med:.2f})")
        for ax in axes[row]:
            ax.axhline(0, color="k", lw=0.5)
            ax.grid(alpha=0.3)
    axes[0, 0].set_ylim(-10, 10)
    axes[1, 0].set_xlabel("measured range [m]")
    axes[1, 1].set_xlabel("ground-truth heading [deg]")
    axes[0, 0].legend(markerscale=8, fontsize=8)
    return _save(fig, path)


def plot_lag(cal: Calibration, path: Path) -> Path | None:
    """RMS ToF residual against a shift of the ground truth."""
    if cal.lag is None:
        return None
    fig = _figure(6, 3.5)
    ax = fig.add_subplot()
    ax.plot(cal.lag.lag_s * 1000, np.sqrt(cal.lag.cost) * 100, "o-", ms=3)
    ax.axvline(cal.lag.best.value * 1000, color="tab:red", ls=":")
    ax.set_xlabel("lag [ms] (ground truth taken this much earlier)")
    ax.set_ylabel("RMS residual of inliers [cm]")
    ax.set_title(f"ToF lag {cal.lag.best.value * 1000:.1f} +- {cal.lag.best.std * 1000:.1f} ms")
    ax.grid(alpha=0.3)
    return _save(fig, path)


# ------------------------------------------------------------------------------------- HTML
def _fmt(x: float, digits: int = 4) -> str:
    if x is None or not math.isfinite(x):
        return "-"
    return f"{x:.{digits}g}"


def _est_row(label: str, e: Estimate, digits: int = 5) -> str:
    seg = "" if e.segment is None else f" {e.segment[0]:.1f}-{e.segment[1]:.1f} s"
    return (f"<tr><td>{html.escape(label)}</td><td>{_fmt(e.value, digits)}</td><td>{_fmt(e.std, 2)}</td>"
            f"<td>{html.escape(e.unit)}</td><td>{e.n}</td><td>{html.escape(e.source + seg)}</td>"
            f"<td>{html.escape(e.method)}</td></tr>")


def _table(rows: list[str]) -> str:
    head = "<tr><th>figure</th><th>value</th><th>std</th><th>unit</th><th>n</th><th>source</th><th>method</th></tr>"
    return f"<table>{head}{''.join(rows)}</table>"


def _html(cal: Calibration, images: dict[str, Path]) -> str:
    parts = [f"<!doctype html><html><head><meta charset='utf-8'>{GENERATOR_META}<title>arenaloc calibration</title><style>",
             "body{font-family:sans-serif;max-width:1100px;margin:2em auto;color:#222}"
             "table{border-collapse:collapse;margin:0.5em 0 1.5em;font-size:13px}"
             "td,th{border:1px solid #ccc;padding:3px 8px;text-align:left}th{background:#f3f3f3}"
             "img{max-width:100%;border:1px solid #eee;margin:0.5em 0}",
             "</style></head><body><h1>arenaloc calibration</h1>",
             f"<p>Logs: {html.escape(', '.join(cal.logs))}. Segments are on each log's row clock.</p>"]
    roles = "".join(f"<tr><td>{html.escape(k)}</td><td>{html.escape(', '.join(v))}</td></tr>"
                    for k, v in cal.roles.items())
    parts.append(f"<h2>Which log served what</h2><table>{roles}</table>")
    if cal.gyro is not None:
        g = cal.gyro
        rows = [f"<tr><td>yaw axis</td><td>column {g.axis.axis}, sign {g.axis.sign:+d}</td><td>-</td><td></td>"
                f"<td>{g.axis.n}</td><td>{html.escape(g.axis.source)}</td><td>{html.escape(g.axis.method)}: "
                f"{', '.join(_fmt(s, 3) for s in g.axis.scores)}</td></tr>",
                _est_row("bias (board units)", g.bias, 5), _est_row("white noise", g.noise),
                _est_row("scale factor", g.scale, 5)]
        rows += [_est_row(f"scale check {c.source}", c) for c in g.scale_checks]
        rows += [_est_row(f"bias, other segment {b.source}", b) for b in g.bias_repeatability]
        if g.allan is not None:
            rows += [_est_row("angle random walk", g.allan.arw), _est_row("bias instability", g.allan.bias_instability)]
        parts.append("<h2>Gyroscope</h2>" + _table(rows))
    if "allan" in images:
        parts.append(_img(images["allan"]))
    if cal.accel is not None:
        a = cal.accel
        def ax_row(lbl: str, e) -> str:
            return (f"<tr><td>{lbl}</td><td>column {e.axis}, sign {e.sign:+d}</td><td>-</td><td></td>"
                    f"<td>{e.n}</td><td>{html.escape(e.source)}</td><td>{html.escape(e.method)} "
                    f"(score {_fmt(e.score, 3)})</td></tr>")

        rows = [ax_row("up (gravity)", a.gravity_axis), _est_row("|g| as read", a.gravity),
                ax_row("forward", a.forward), ax_row("left", a.left),
                _est_row("rest bias forward", a.bias_forward), _est_row("rest bias left", a.bias_left),
                _est_row("noise forward", a.noise_forward), _est_row("noise left", a.noise_left)]
        rows += [_est_row("bias repeatability", e) for e in a.bias_repeatability]
        parts.append("<h2>Accelerometer</h2>" + _table(rows))
    if "stillness" in images:
        parts.append("<h3>Stationary segments</h3>" + _img(images["stillness"]))
    if cal.mag is not None:
        m = cal.mag
        rows = [_est_row("hard iron x", m.hard_iron_T[0], 4), _est_row("hard iron y", m.hard_iron_T[1], 4),
                _est_row("heading offset", m.heading_offset)]
        rows += [_est_row(f"heading error std, {e.source}", e) for e in m.heading_std_by_log]
        parts.append(f"<h2>Magnetometer</h2><p><b>{html.escape(m.verdict)}</b></p>" + _table(rows))
    if "mag" in images:
        parts.append(_img(images["mag"]))
    if cal.tof is not None:
        t = cal.tof
        rows = []
        for i, s in enumerate(t.streams):
            rows += [_est_row(f"{s} angle", t.angles_deg[i]), _est_row(f"{s} lever x", t.lever_x_m[i]),
                     _est_row(f"{s} lever y", t.lever_y_m[i]), _est_row(f"{s} range noise", t.noise_m[i]),
                     _est_row(f"{s} range bias", t.bias_m[i]), _est_row(f"{s} outlier rate", t.outlier_rate[i])]
        rows += [_est_row(f"wall {k}", e) for k, e in zip(("x_min", "x_max", "y_min", "y_max"), t.walls_m)]
        rows += [_est_row(f"heading offset {e.source}", e) for e in t.offsets_deg]
        parts.append("<h2>Time-of-Flight geometry</h2>" + _table(rows))
        thr = ("none needed" if t.signal_threshold_kcps is None else f"{t.signal_threshold_kcps:g} kcps")
        parts.append(f"<p>Suggested minimum signal strength: <b>{thr}</b>.</p>")
        res = "".join(f"<tr><td>{b.log}</td><td>{b.n}</td><td>{b.median_abs_m * 100:.2f}</td>"
                      f"<td>{a.median_abs_m * 100:.2f}</td><td>{b.rms_m * 100:.2f}</td><td>{a.rms_m * 100:.2f}</td>"
                      f"<td>{a.outlier_rate * 100:.2f}</td></tr>" for b, a in zip(t.before, t.after))
        parts.append("<h3>Residuals per log (cm)</h3><table><tr><th>log</th><th>n</th><th>median |r| before</th>"
                     "<th>median |r| after</th><th>RMS before</th><th>RMS after</th><th>outliers after [%]</th></tr>"
                     f"{res}</table>")
        if t.loo:
            spread = "".join(f"<tr><td>{k}</td><td>{_fmt(v, 3)}</td><td>{_fmt(t.loo['std'][k], 3)}</td></tr>"
                             for k, v in t.loo["spread_max_minus_min"].items())
            held = "".join(f"<tr><td>{h['log']}</td><td>{h['median_abs_m'] * 100:.2f}</td>"
                           f"<td>{h['offset_deg']:.2f}</td></tr>" for h in t.loo["held_out"])
            parts.append("<h3>Leave one log out</h3><table><tr><th>parameter</th><th>max - min</th><th>std</th></tr>"
                         f"{spread}</table><table><tr><th>held-out log</th><th>median |r| [cm]</th>"
                         f"<th>its offset [deg]</th></tr>{held}</table>")
    if "tof" in images:
        parts.append(_img(images["tof"]))
    if cal.lag is not None:
        rows = [_est_row("ToF lag (all logs)", cal.lag.best)]
        rows += [_est_row(f"ToF lag {e.source}", e) for e in cal.lag.by_log]
        parts.append("<h2>Timing</h2>" + _table(rows))
    if "lag" in images:
        parts.append(_img(images["lag"]))
    if cal.rates:
        rr = "".join(f"<tr><td>{r.log}</td><td>{r.stream}</td><td>{r.readings}</td><td>{r.rate_hz_row_clock:.2f}</td>"
                     f"<td>{r.rate_hz_physical:.2f}</td><td>{r.gaps}</td></tr>" for r in cal.rates)
        parts.append("<h3>Stream rates</h3><table><tr><th>log</th><th>stream</th><th>readings</th>"
                     f"<th>rate, row clock [Hz]</th><th>rate, physical [Hz]</th><th>gaps</th></tr>{rr}</table>")
    parts.append("</body></html>")
    return "\n".join(parts)


def _img(path: Path) -> str:
    data = base64.b64encode(path.read_bytes()).decode("ascii")
    return f"<img alt='{html.escape(path.stem)}' src='data:image/png;base64,{data}'>"


#: The figures a calibration report may hold (a figure without data is not drawn).
FIGURES = ("allan", "stillness", "mag", "tof", "lag")


def report_files(out_dir: str | Path) -> list[tuple[Path, OutputKind]]:
    """The files :func:`write_report` may write into ``out_dir``, each with its kind (for
    :func:`arenaloc.io.atomic.check_outputs`, before any work)."""
    out = Path(out_dir)
    return [(out / f"{key}.png", REPORT_FIGURE) for key in FIGURES] + [(out / "index.html", REPORT_PAGE)]


def write_report(cal: Calibration, logs: list[SensorLog], out_dir: str | Path) -> Path:
    """Write the plots and ``index.html`` into ``out_dir``; returns the HTML file's path."""
    from ..io.atomic import check_outputs, output_folder, write_text_atomic

    out = output_folder(out_dir, "report folder")
    check_outputs(report_files(out))
    images: dict[str, Path] = {}
    plots = {"allan": lambda p: plot_allan(cal, p), "stillness": lambda p: plot_stillness(cal, logs, p),
             "mag": lambda p: plot_mag(cal, logs, p), "tof": lambda p: plot_tof(cal, p), "lag": lambda p: plot_lag(cal, p)}
    for key in FIGURES:  # the names report_files checked
        p = plots[key](out / f"{key}.png")
        if p is not None:
            images[key] = p
    return write_text_atomic(out / "index.html", _html(cal, images), REPORT_PAGE)
