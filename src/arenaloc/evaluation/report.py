"""Self-contained HTML reports: one page per log (figures embedded as PNG) and an index page.

Each page carries :data:`~arenaloc.io.own.GENERATOR_META`: a later report replaces its own pages,
never someone's ``index.html`` (:func:`report_files`).
"""

from __future__ import annotations

import base64
import html
import io
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..estimator.batch import Estimate
from ..io.own import GENERATOR_META, REPORT_PAGE, OutputKind
from ..log import SensorLog
from .consistency import CHI2_999_1DOF, CHI2_999_3DOF, ConsistencyFlag, consistency_flags
from .metrics import (CHI2_95_1DOF, CHI2_95_3DOF, Accuracy, Evaluation, SmoothedFigures, path_length_m,
                      sensor_stats)

STYLE = """
body { font-family: system-ui, sans-serif; margin: 1.5em auto; max-width: 1100px; color: #222; }
table { border-collapse: collapse; margin: 0.5em 0 1.2em; }
th, td { border: 1px solid #ccc; padding: 3px 9px; text-align: right; font-size: 0.9em; }
th { background: #f2f2f2; } td.l, th.l { text-align: left; }
img { max-width: 100%; border: 1px solid #eee; margin: 0.4em 0; }
.note { color: #555; font-size: 0.9em; } h1 { font-size: 1.5em; } h2 { font-size: 1.15em; margin-top: 1.4em; }
.flag { color: #8a1c00; background: #fff0e8; border: 1px solid #e0a080; padding: 1px 6px; border-radius: 3px;
        font-size: 0.85em; white-space: nowrap; }
tr.flagged td { background: #fff6f0; }
div.flags { border: 2px solid #d0502a; background: #fff4ee; padding: 0.4em 1em; margin: 0.8em 0; }
div.flags h2 { margin-top: 0.3em; color: #8a1c00; }
"""


@dataclass(frozen=True)
class ReportEntry:
    """One log's result as the index lists it."""

    log: str
    page: str
    evaluation: Evaluation | None
    samples: int
    duration_s: float
    runtime_s: float
    flags: tuple[ConsistencyFlag, ...] = ()
    smoothed: SmoothedFigures | None = None


def run_flags(est: Estimate, evaluation: Evaluation | None) -> list[ConsistencyFlag]:
    """The consistency flags of a run (see :mod:`arenaloc.evaluation.consistency`)."""
    return consistency_flags(evaluation.sensors if evaluation is not None else sensor_stats(est.diagnostics, est.tof_names),
                             evaluation)


def _flag_badge(flag: ConsistencyFlag) -> str:
    return (f"<span class='flag' title='{html.escape(flag.line())}'>inconsistent {html.escape(flag.subject)}: "
            f"{html.escape(flag.cause.value)}</span>")


def _flags_box(flags: list[ConsistencyFlag]) -> str:
    """The page's warning box: each figure far outside its bound and what it points at."""
    if not flags:
        return ""
    items = "".join(f"<li><b>{html.escape(f.subject)}</b>: {html.escape(f.figure)} {f.value:.3g}, bound "
                    f"{f.bound:.2f}: points at <b>{html.escape(f.cause.value)}</b>: {html.escape(f.evidence)}.</li>"
                    for f in flags)
    return (f"<div class='flags' id='consistency-flags'><h2>Inconsistent run</h2><ul>{items}</ul>"
            f"<p class='note'>Flagged when the NEES mean of (x, y, yaw) exceeds {CHI2_999_3DOF:.2f} or a sensor's NIS "
            f"mean exceeds {CHI2_999_1DOF:.2f}, the 99.9% points of chi-square with 3 and 1 degrees of freedom.</p></div>")


def _png(fig) -> str:  # noqa: ANN001 - matplotlib Figure
    import matplotlib.pyplot as plt

    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=90)
    plt.close(fig)
    return "data:image/png;base64," + base64.b64encode(buf.getvalue()).decode("ascii")


def _f(v: float, digits: int = 4) -> str:
    return "-" if v is None or not np.isfinite(v) else f"{v:.{digits}f}"


def _pct(v: float) -> str:
    return "-" if v is None or not np.isfinite(v) else f"{100 * v:.1f}%"


def _table(header: list[str], rows: list[list[str]]) -> str:
    head = "".join(f"<th class='l'>{html.escape(header[0])}</th>" + "".join(f"<th>{html.escape(h)}</th>" for h in header[1:]))
    body = "".join("<tr>" + f"<td class='l'>{html.escape(r[0])}</td>" + "".join(f"<td>{html.escape(c)}</td>" for c in r[1:])
                   + "</tr>" for r in rows)
    return f"<table><tr>{head}</tr>{body}</table>"


def _smoothing_table(log: SensorLog, est: Estimate, evaluation: Evaluation | None, smoothed: Estimate) -> str:
    """The filter's and the smoother's headline figures side by side (and ground truth's path length)."""
    s = SmoothedFigures.of(smoothed.X, smoothed.P, smoothed.runtime_s, log.ground_truth)
    a = evaluation.accuracy if evaluation is not None else None
    sa = s.accuracy

    def figures(acc: Accuracy | None, nees_mean: float) -> list[str]:
        if acc is None:
            return ["-"] * 5
        return [_f(acc.position_rmse_m), _f(acc.yaw_rmse_deg, 2), _f(acc.max_position_error_m),
                _f(acc.final_position_error_m), _f(nees_mean, 2)]

    gt = log.ground_truth
    rows = [["filter", *figures(a, evaluation.nees_mean if evaluation is not None else float("nan")),
             _f(path_length_m(est.X), 3), f"{est.runtime_s:.3f}"],
            ["smoothed", *figures(sa, s.nees_mean), _f(s.path_length_m, 3), f"{s.runtime_s:.3f}"]]
    if gt is not None:
        rows.append(["ground truth", *["-"] * 5, _f(path_length_m(gt.position_m), 3), "-"])
    return _table(["estimate", "position RMSE [m]", "yaw RMSE [deg]", "max error [m]", "final error [m]",
                   "NEES mean", "path length [m]", "time [s]"], rows)


def heading_table(a: Accuracy) -> str:
    """HTML table of what the run knows of its heading (see :func:`arenaloc.evaluation.metrics.accuracy`).

    The frame-aligned figures are the fair ones for a blind start, whose frame its start heading
    defines, and for a start from motion capture, whose rigid body's heading differs from the
    sensors' by a constant no sensor sees.
    """
    return _table(["heading", "value"], [
        ["best constant frame offset, estimate less truth [deg]", _f(a.yaw_frame_offset_deg, 2)],
        ["yaw RMSE after removing that offset [deg]", _f(a.yaw_aligned_rmse_deg, 2)],
        ["largest deviation from that offset after the first second [deg]", _f(a.yaw_aligned_max_deviation_deg, 2)],
        ["RPE yaw over 1 s [deg]", _f(a.rpe_yaw_rmse_deg, 3)],
        ["yaw std 1 s after the start [deg]", _f(a.yaw_std_after_start_deg, 2)],
        ["yaw NEES in the start's frame, mean (1 if consistent)", _f(a.yaw_nees_mean, 2)],
    ])


def log_page(log: SensorLog, est: Estimate, evaluation: Evaluation | None, walls: np.ndarray, n_tof: int,
             flags: list[ConsistencyFlag] | None = None, smoothed: Estimate | None = None,
             unconstrained: Sequence[dict] = ()) -> str:
    """HTML of one log's report (``flags``: its consistency flags, computed when not given; ``smoothed``:
    the RTS-smoothed estimate, measured beside the filter's and drawn on the trajectory plot;
    ``unconstrained``: the stretches where the ranges left a direction undetermined, as
    :meth:`arenaloc.evaluation.observability.Unconstrained.to_dict` gives them)."""
    from . import plots

    flags = run_flags(est, evaluation) if flags is None else flags

    parts = [f"<!doctype html><html><head><meta charset='utf-8'>{GENERATOR_META}<title>arenaloc: {html.escape(log.name)}</title>"
             f"<style>{STYLE}</style></head><body>",
             f"<p><a href='index.html'>all logs</a></p><h1>{html.escape(log.name)}</h1>",
             f"<p class='note'>{log.n_samples} rows, {log.duration_s:.2f} s; start: {html.escape(est.init)}; "
             f"filter time {est.runtime_s * 1e3:.1f} ms; sensor frame yaw offset "
             f"{np.degrees(est.frame_yaw_offset_rad):+.2f} deg.</p>", _flags_box(flags)]
    if evaluation is not None:
        a = evaluation.accuracy
        parts.append("<h2>Accuracy</h2>")
        parts.append(_table(["figure", "value"], [
            ["position RMSE [m] (all rows with ground truth)", _f(a.position_rmse_m)],
            ["position RMSE without ground-truth glitch rows [m]", _f(evaluation.position_rmse_without_glitches_m)],
            ["yaw RMSE [deg]", _f(a.yaw_rmse_deg, 2)],
            ["max / final position error [m]", f"{_f(a.max_position_error_m)} / {_f(a.final_position_error_m)}"],
            ["mean error x, y [m]", ", ".join(_f(v) for v in evaluation.position_error_mean_m)],
            ["error std x, y [m]", ", ".join(_f(v) for v in evaluation.position_error_std_m)],
            ["yaw error mean / std [deg]", f"{_f(evaluation.yaw_error_mean_deg, 2)} / {_f(evaluation.yaw_error_std_deg, 2)}"],
            [f"RPE over {evaluation.rpe_delta_s:g} s, SE(2): translation [m] / rotation [deg]",
             f"{_f(evaluation.rpe_translation_rmse_m)} / {_f(evaluation.rpe_rotation_rmse_deg, 2)}"],
            ["rows used: position / yaw", f"{a.position_samples} / {a.yaw_samples}"],
            ["rows excluded: position (no truth) / yaw (invalid quaternion)",
             f"{a.excluded_position_rows} / {a.excluded_yaw_rows}"],
            ["ground-truth glitch rows (lag before a jump)", str(evaluation.glitch_rows)],
        ]))
        parts.append(heading_table(a))
        if smoothed is not None:
            parts.append(_smoothing_table(log, est, evaluation, smoothed))
        parts.append(_table(["segment", "rows", "position RMSE [m]"],
                            [[k, str(evaluation.segment_rows[k]), _f(v)] for k, v in evaluation.segment_rmse_m.items()]))
        parts.append("<h2>Consistency</h2>")
        parts.append(f"<p class='note'>NEES of (x, y, yaw): mean {_f(evaluation.nees_mean, 2)} (3 for a consistent "
                     f"filter), {_pct(evaluation.nees_within_95)} of {evaluation.nees_rows} rows inside the 95% "
                     f"bound {CHI2_95_3DOF:.2f}. NIS of accepted updates: mean 1 and 95% inside {CHI2_95_1DOF:.2f} for a "
                     "consistent sensor model.</p>")
        parts.append(_table(["sensor", "readings", "accepted", "rejected (by reason)", "NIS mean", "NIS in 95%"],
                            [[s.sensor, str(s.readings), str(s.accepted),
                              ", ".join(f"{k}: {v}" for k, v in s.rejected.items()) or "-",
                              _f(s.nis_mean, 2), _pct(s.nis_within_95)] for s in evaluation.sensors]))
        parts.append(f"<img alt='errors' src='{_png(plots.errors(log, est))}'>")
    elif smoothed is not None:
        parts.append("<h2>Smoothing</h2>" + _smoothing_table(log, est, evaluation, smoothed))
    episodes = est.divergence_episodes()
    parts.append("<h2>Filter health</h2>")
    parts.append("<p class='note'>Divergence detector: moving mean of ToF NIS (about 1 when consistent) above its "
                 "threshold for a sustained time (see <code>[health]</code> in the config).</p>")
    parts.append(_table(["diverging from [s]", "to [s]", "median ToF NIS", "ended by"],
                        [[f"{e.start_s - log.t_s[0]:.2f}", f"{e.end_s - log.t_s[0]:.2f}", f"{e.median_tof_nis:.1f}",
                          e.ended_by] for e in episodes]) if episodes else "<p>No divergence detected.</p>")
    searches = est.relocalizations
    if searches:
        times = est.row_time(np.array([r.t_s for r in searches]))
        parts.append(f"<p>Relocalizations: {sum(r.applied for r in searches)} reset the filter, "
                     f"{sum(r.ambiguous for r in searches)} found several poses and none clearly.</p>")
        parts.append(_table(["at [s]", "outcome", "poses that fit", "why ambiguous", "moved [m]", "turned [deg]"],
                            [[f"{t - log.t_s[0]:.2f}", r.outcome.value, str(len(r.hypotheses)),
                              r.reason.value.replace("_", " ") if r.ambiguous else "-", _f(r.moved_m, 3),
                              _f(r.turned_deg, 1)] for r, t in zip(searches, times)]))
    parts.append("<p class='note'>Directions the ranges did not constrain: stretches of at least 1 s in which the "
                 "accepted ToF readings of the last second fixed some direction of the position to worse than 5 cm "
                 "(the filter carries it by dead reckoning there; its covariance should grow).</p>")
    parts.append(_table(["from [s]", "to [s]", "direction [deg]", "the ranges fixed it to [m]",
                         "filter's std at the end [m]", "largest error along it [m]"],
                        [[f"{u['start_s'] - log.t_s[0]:.2f}", f"{u['end_s'] - log.t_s[0]:.2f}",
                          f"{u['direction_deg']:.0f}", "not at all" if u["ranges_std_m"] is None
                          else _f(u["ranges_std_m"], 3), _f(u["reported_std_m"], 3),
                          "-" if u["max_error_m"] is None else _f(u["max_error_m"], 3)] for u in unconstrained])
                 if unconstrained else "<p>The ranges constrained every direction throughout.</p>")
    repairs = est.covariance_repairs
    parts.append(f"<p>Covariance repaired {repairs} times: the uncertainty reported around them is not to be "
                 "trusted.</p>" if repairs else "<p>Covariance sound after every reading (no repair).</p>")
    parts.append(f"<h2>Trajectory</h2><img alt='trajectory' src='{_png(plots.trajectory(log, est, walls, smoothed=smoothed))}'>")
    parts.append(f"<h2>ToF readings</h2><img alt='tof' src='{_png(plots.tof_ranges(log, est, n_tof))}'>")
    parts.append(f"<h2>Innovations</h2><img alt='nis' src='{_png(plots.innovations(log, est, n_tof))}'>")
    parts.append(f"<h2>Sensor use</h2><img alt='usage' src='{_png(plots.sensor_usage(log, est, n_tof))}'>")
    parts.append("</body></html>")
    return "\n".join(parts)


def index_page(entries: list[ReportEntry]) -> str:
    """HTML of the multi-log summary (the table the coursework write-up gives), inconsistent runs flagged."""
    rows = []
    for e in entries:
        ev = e.evaluation
        a = ev.accuracy if ev is not None else None
        badges = " ".join(_flag_badge(f) for f in e.flags) or "-"
        row_class = " class='flagged'" if e.flags else ""
        rows.append(f"<tr{row_class}>"
                    f"<td class='l'><a href='{html.escape(e.page)}'>{html.escape(e.log)}</a></td>"
                    f"<td>{e.samples}</td><td>{e.duration_s:.2f}</td><td>{e.runtime_s * 1e3:.1f}</td>"
                    f"<td>{_f(a.position_rmse_m) if a else '-'}</td><td>{_f(a.yaw_rmse_deg, 2) if a else '-'}</td>"
                    f"<td>{_f(a.max_position_error_m) if a else '-'}</td><td>{_f(a.final_position_error_m) if a else '-'}</td>"
                    f"<td>{_f(ev.nees_mean, 2) if ev else '-'}</td><td class='l'>{badges}</td></tr>")
        if e.smoothed is not None:
            s, sa = e.smoothed, e.smoothed.accuracy
            rows.append(f"<tr class='smoothed'><td class='l'>{html.escape(e.log)} (smoothed)</td><td>-</td><td>-</td>"
                        f"<td>{s.runtime_s * 1e3:.1f}</td>"
                        f"<td>{_f(sa.position_rmse_m) if sa else '-'}</td><td>{_f(sa.yaw_rmse_deg, 2) if sa else '-'}</td>"
                        f"<td>{_f(sa.max_position_error_m) if sa else '-'}</td>"
                        f"<td>{_f(sa.final_position_error_m) if sa else '-'}</td>"
                        f"<td>{_f(s.nees_mean, 2) if sa else '-'}</td><td class='l'>-</td></tr>")
    head = ("<tr><th class='l'>log</th><th>rows</th><th>duration [s]</th><th>filter [ms]</th><th>position RMSE [m]</th>"
            "<th>yaw RMSE [deg]</th><th>max error [m]</th><th>final error [m]</th><th>NEES mean</th>"
            "<th class='l'>consistency</th></tr>")
    note = (f"<p class='note'>consistency: runs whose NEES mean exceeds {CHI2_999_3DOF:.2f} or a sensor whose NIS mean "
            f"exceeds {CHI2_999_1DOF:.2f} (99.9% chi-square points), with what the evidence points at; "
            "details on each log's page. A <i>(smoothed)</i> row is the RTS smoother's estimate of that log "
            "(<code>run --smooth</code>; its time in the filter column).</p>")
    return (f"<!doctype html><html><head><meta charset='utf-8'>{GENERATOR_META}<title>arenaloc report</title>"
            f"<style>{STYLE}</style>"
            f"</head><body><h1>arenaloc report</h1><table>{head}{''.join(rows)}</table>{note}</body></html>")


def report_files(out_dir: str | Path, log_names: Sequence[str]) -> list[tuple[Path, OutputKind]]:
    """The files :func:`write_report` writes into ``out_dir`` for logs named ``log_names``, each with its
    kind (for :func:`arenaloc.io.atomic.check_outputs`, before any work)."""
    out = Path(out_dir)
    return [(out / f"{name}.html", REPORT_PAGE) for name in log_names] + [(out / "index.html", REPORT_PAGE)]


def write_report(items: list[tuple[SensorLog, Estimate, Evaluation | None]], out_dir: str | Path,
                 walls: np.ndarray, n_tof: int, progress: Callable[[str], None] | None = None,
                 smoothed: Sequence[Estimate | None] = (), unconstrained: Sequence[Sequence[dict]] = ()) -> Path:
    """Write one page per log and ``index.html`` into ``out_dir``; returns the index path.

    ``progress`` gets one line per page as it starts (a page takes a second or two: its plots).
    ``smoothed``, in the order of ``items`` (None or missing: that log was not smoothed), the
    smoothed estimates shown beside the filter's; ``unconstrained``, likewise, each run's stretches
    where a direction was unconstrained (:func:`log_page`).
    Each page is written atomically (:mod:`arenaloc.io.atomic`).
    """
    from ..io.atomic import check_outputs, output_folder, write_text_atomic

    out = output_folder(out_dir, "report folder")
    check_outputs(report_files(out, [log.name for log, _, _ in items]))  # before the first page, not at the index
    entries = []
    for k, (log, est, ev) in enumerate(items):
        if progress is not None:
            progress(f"writing report page {k + 1}/{len(items)}: {log.name} ...")
        page = f"{log.name}.html"
        flags = run_flags(est, ev)
        sm = smoothed[k] if k < len(smoothed) else None
        gaps = unconstrained[k] if k < len(unconstrained) else ()
        write_text_atomic(out / page, log_page(log, est, ev, walls, n_tof, flags, sm, gaps), REPORT_PAGE)
        entries.append(ReportEntry(log.name, page, ev, log.n_samples, log.duration_s, est.runtime_s, tuple(flags),
                                   SmoothedFigures.of(sm.X, sm.P, sm.runtime_s, log.ground_truth) if sm is not None else None))
    return write_text_atomic(out / "index.html", index_page(entries), REPORT_PAGE)
