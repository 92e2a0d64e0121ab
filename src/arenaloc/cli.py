"""The `arenaloc` command line.

Heavy modules (numba, matplotlib, mat-io) are imported inside the commands that need them so
that ``arenaloc --help`` and small commands start quickly.
"""

from __future__ import annotations

import os
import re
import sys
from dataclasses import replace
from pathlib import Path

import click

from .errors import ArenalocError


def _echo_err(msg: str) -> None:
    click.echo(msg, err=True)


def _warn(line: str) -> None:
    """The pipeline's ``notify`` for warnings: one line on stderr."""
    _echo_err(f"arenaloc: warning: {line}")


def _notice(line: str) -> None:
    """The pipeline's ``notify`` for progress of slow steps: one line on stderr."""
    _echo_err(f"arenaloc: {line}")


def _load_config_checked(path: Path | None):  # noqa: ANN202 - EstimatorConfig
    """The config (shipped profile, ``path`` merged over it); a warning line per implausible setting."""
    from .config import implausible_settings, load_config

    config = load_config(path)
    for warning in implausible_settings(config):
        _warn(f"{path if path is not None else 'the shipped profile'}: {warning}")
    return config


def _fmt_list(values: list[float]) -> str:
    return "[" + ", ".join(f"{v:.4g}" for v in values) + "]"


def _print_summary(summary, out) -> None:  # noqa: ANN001 - LogSummary, text stream
    w = out.write
    w(f"{summary.log}: {summary.samples} rows, {summary.duration_s:.2f} s, timebase dt {summary.timebase_dt_s * 1e3:.2f} ms\n")
    w(f"  {'stream':<9} {'readings':>8} {'rate_hz':>8} {'phys_hz':>8} {'max_gap_s':>9} {'gaps':>5} {'nan':>5}  range\n")
    for s in summary.streams:
        phys = f"{s.physical_rate_hz:>8.2f}" if s.physical_rate_hz is not None else f"{'-':>8}"
        w(f"  {s.name:<9} {s.readings:>8} {s.rate_hz:>8.2f} {phys} {s.max_interval_s:>9.3f} {s.gaps:>5} {s.nan_count:>5}"
          f"  min {_fmt_list(s.minimum)} max {_fmt_list(s.maximum)}\n")
        if s.status_histogram is not None:
            hist = ", ".join(f"{k}: {v}" for k, v in s.status_histogram.items())
            changes = s.any_change_rate_hz or 0.0
            # Said only where it holds: more changed rows than distances (10% over the reading rate).
            why = " (ambient/signal update between distances)" if changes > 1.1 * s.rate_hz else ""
            w(f"  {'':<9} range status histogram {{{hist}}}; rows with any change {changes:.2f} Hz{why}\n")
    gt = summary.ground_truth
    if gt is None:
        w("  ground truth: none\n")
    else:
        inv = gt.invalid_quaternion_rows
        shown = ", ".join(str(i) for i in inv[:8]) + (" ..." if len(inv) > 8 else "")
        w(f"  ground truth: {gt.rows} rows; invalid quaternion rows: {len(inv)}"
          + (f" ({shown})" if inv else "") + "\n")
        jumps = gt.position_jump_rows
        shown = ", ".join(str(i) for i in jumps[:8]) + (" ..." if len(jumps) > 8 else "")
        w(f"  {'':<14}position jumps > 1.5 cm in one sample: {len(jumps)}" + (f" (rows {shown})" if jumps else "")
          + f"; largest step {gt.max_step_m * 100:.1f} cm; non-finite rows {gt.nonfinite_position_rows}\n")


class Number(click.FloatRange):
    """click's ``FloatRange`` that also refuses NaN (which passes every comparison) and, unless
    ``inf_ok``, infinity: ``--rate nan`` is a typo, not a rate."""

    def __init__(self, *args, inf_ok: bool = False, **kwargs) -> None:  # noqa: ANN002, ANN003 - FloatRange's
        super().__init__(*args, **kwargs)
        self.inf_ok = inf_ok

    def convert(self, value, param, ctx):  # noqa: ANN001, ANN201 - click's signature
        import math

        rv = super().convert(value, param, ctx)
        if math.isnan(rv) or (math.isinf(rv) and not self.inf_ok):
            self.fail(f"{value!r} is not a finite number", param, ctx)
        return rv


#: More worker processes than this is a typo, not a machine (each one is a Python process).
MAX_JOBS = 1024


@click.group(context_settings={"help_option_names": ["-h", "--help"]})
@click.version_option(package_name="arenaloc")
def cli() -> None:
    """arenaloc: 2D localization of a ground robot in a walled arena (IMU + ToF EKF)."""


def _print_topics(log: str, topics: list) -> None:
    """A bag's topics, one line each, on stdout."""
    sys.stdout.write(f"{log}: bag topics\n")
    for row in topics:
        sys.stdout.write(f"  {row.topic:<32} {row.msgtype:<40} {row.messages:>7} msgs {row.rate_hz:>8.2f} Hz"
                         f"  -> {row.use}\n")
    sys.stdout.flush()


@cli.command()
@click.argument("logs", nargs=-1, required=True, type=click.Path(path_type=Path))
@click.option("--json", "as_json", is_flag=True, help="Print one JSON array (one object per log) to stdout.")
@click.option("--config", "config_path", type=click.Path(path_type=Path), default=None,
              help="TOML file whose [input] section maps CSV columns, MAT signals and bag topics.")
def inspect(logs: tuple[Path, ...], as_json: bool, config_path: Path | None) -> None:
    """Show the streams of each LOG: readings, true rates, gaps, ranges, ground-truth quality.

    For a bag or MCAP file, first its topics: type, messages, rate, and what arenaloc reads from each.
    A LOG that cannot be read gets one error line and the others are still shown; the exit code
    is then 2 (70 for an internal error).
    """
    from .jsonutil import dumps
    from .pipeline import bag_topics, inspect_logs

    config = _load_config_checked(config_path)
    out = []
    failed = 0
    for p in logs:
        # One unreadable log does not hide the others: its error line, then the next log.
        topics = None
        try:
            topics = bag_topics(p, config)
            summary = inspect_logs([p], notify=_warn, config=config)[0]
        except ArenalocError as exc:
            # A bag whose topics arenaloc does not read as mapped still shows them: what a mapping needs.
            if topics is not None:
                if as_json:
                    out.append({"log": p.stem, "path": str(p), "error": str(exc),
                                "topics": [row.to_dict() for row in topics]})
                else:
                    _print_topics(p.stem, topics)
            _echo_err(f"arenaloc: error: {exc}")
            failed = max(failed, 2)
            continue
        except Exception as exc:  # noqa: BLE001 - as run: a bug on one log names it and loses no other
            if os.environ.get("ARENALOC_DEBUG"):
                raise
            _echo_err(f"arenaloc: internal error: {p}: {type(exc).__name__}: {exc} (set ARENALOC_DEBUG=1 for a traceback)")
            failed = 70
            continue
        if as_json:
            d = summary.to_dict()
            if topics is not None:
                d["topics"] = [row.to_dict() for row in topics]
            out.append(d)
            continue
        if topics is not None:
            _print_topics(summary.log, topics)
        _print_summary(summary, sys.stdout)
        sys.stdout.flush()
    if as_json:
        click.echo(dumps(out))
    if failed:
        sys.exit(failed)


def _metrics_row(result: dict) -> str:
    """One line of the `run` table from a result's ``to_dict()``."""
    if "position_rmse_m" not in result:
        return f"{result['log']:<16} {result['samples']:>7} {result['duration_s']:>8.2f} {result['runtime_s']:>8.3f}   (no ground truth)"
    return (f"{result['log']:<16} {result['samples']:>7} {result['duration_s']:>8.2f} {result['runtime_s']:>8.3f}"
            f" {result['position_rmse_m']:>9.4f} {result['yaw_rmse_deg']:>8.2f} {result['max_position_error_m']:>8.3f}"
            f" {result['final_position_error_m']:>9.3f}")


METRICS_HEADER = (f"{'log':<16} {'samples':>7} {'dur_s':>8} {'run_s':>8} {'pos_rmse':>9} {'yaw_deg':>8}"
                  f" {'max_m':>8} {'final_m':>9}")


@cli.command()
@click.argument("logs", nargs=-1, required=True, type=click.Path(path_type=Path))
@click.option("-o", "--out", "out_dir", type=click.Path(path_type=Path), default=Path("."), show_default=True,
              help="Folder for <log>_estimated.mat / .csv / .tum.")
@click.option("--config", "config_path", type=click.Path(path_type=Path), default=None,
              help="TOML file merged over the shipped robot profile.")
@click.option("--init", "init", default="gt", show_default=True,
              help="Start pose: gt (first valid ground truth), blind (search from ToF readings in the start region), "
                   "global (anywhere in the arena; reports ambiguous start poses) or X,Y,YAW (m, m, deg).")
@click.option("--json", "as_json", is_flag=True, help="Print one JSON array of per-log metrics to stdout.")
@click.option("--covariance", type=click.Choice(["full", "diag", "none"]), default="full", show_default=True,
              help="Covariance kept per row: 8x8, its diagonal, or none (memory for long logs).")
@click.option("--no-write", is_flag=True, help="Do not write estimate files (metrics only).")
@click.option("--compress", is_flag=True,
              help="zlib-compress the .mat file (task2_1: 4.4 MB instead of 7.3 MB, but about ten times slower to write).")
@click.option("--report", "report_dir", type=click.Path(path_type=Path), default=None,
              help="Write an HTML report (one page per log and index.html) into this folder.")
@click.option("--stream", is_flag=True,
              help="Bounded memory for long logs: write the CSV and TUM files chunk by chunk (no .mat, no report).")
@click.option("--smooth", is_flag=True,
              help="Also RTS-smooth each log from the filter's start (uses the readings after each time too: "
                   "offline only, not with --stream); writes <log>_smoothed.mat / .csv / .tum, adds a "
                   "`smoothed` object to --json and the smoothed trajectory to --report.")
@click.option("--jobs", default=1, show_default=True, type=click.IntRange(min=1, max=MAX_JOBS),
              help="Run the logs in this many local worker processes (1: in this process). Output order is kept.")
@click.option("--dask", "dask_address", default=None, metavar="ADDRESS",
              help="Run each log as a task on the dask.distributed scheduler at ADDRESS (e.g. tcp://127.0.0.1:8786); "
                   "workers must see the logs and the output folder at the same paths.")
@click.option("--mcap", "mcap_path", type=click.Path(path_type=Path), default=None,
              help="Also write the estimate, ToF readings (accepted/rejected), walls and ground truth as ROS 2 "
                   "messages in this MCAP file (Foxglove layout: arenaloc/foxglove_layout.json in the package); "
                   "with several logs, FILE_<log>.mcap. Needs arenaloc[ros].")
@click.option("--rosbag", "rosbag_dir", type=click.Path(path_type=Path), default=None,
              help="The same as a ROS 2 bag directory (ros2 bag play DIR); with several logs, DIR_<log>.")
def run(logs: tuple[Path, ...], out_dir: Path, config_path: Path | None, init: str, as_json: bool,
        covariance: str, no_write: bool, compress: bool, report_dir: Path | None, stream: bool, smooth: bool,
        jobs: int, dask_address: str | None, mcap_path: Path | None, rosbag_dir: Path | None) -> None:
    """Estimate the trajectory of each LOG; write estimates, print accuracy where there is ground truth.

    Writes <log>_estimated.mat (X_Est N x 8, P_Est 8 x 8 x N, t), <log>_estimated.csv (states and
    their standard deviations) and <log>_estimated.tum (TUM trajectory) on the log's 200 Hz timebase,
    and <log>_groundtruth.tum beside it where the log has ground truth (evo_ape tum
    <log>_groundtruth.tum <log>_estimated.tum). With --smooth, also <log>_smoothed.mat / .csv / .tum:
    the Rauch-Tung-Striebel smoothed trajectory from the same start (each row's estimate given the
    whole log; its table row follows the filter's, and --json gets a `smoothed` object with its
    accuracy, path_length_m and runtime_s, the time smoothing adds to the filter's run; the
    smoothed .mat has no diagnostics: they are the filter's). LOG may be .mat, .csv, a ROS 1 .bag, an .mcap file
    or a ROS 2 bag directory (CSV columns, MAT signals and bag topics mapped in the config's [input]).
    Warns once per stretch where the filter was diverging (its ToF innovations far above their
    variance for over a second; see the [health] config section), and if its covariance ever
    needed repair (numerical trouble; never on the real logs). Flags a run whose consistency
    figures are far outside their chi-square bounds (NEES mean of x, y, yaw above 16.27, or a
    sensor's NIS mean above 10.83) with what the evidence points at (frame offset, model
    mismatch, ground truth); --json lists them in `consistency_flags`. A LOG that cannot be
    read or run gets one error line and the others still run (with --json it gets an entry
    with `error`); the exit code is then 2 (70 for an internal error).

    Every file is written to a temporary file beside it and renamed into place: an interrupted
    or failed run leaves the previous file whole. A file is replaced only if it is arenaloc's own
    earlier output of its kind (an estimate, a report page): someone's file under an output's name
    is refused before any LOG runs. Outputs are named by the LOG's file name, so
    two LOGs with the same name (a/task.mat, b/task.mat; x.csv, x.mat) are refused before
    either runs. With --report, the metrics (and --json) are printed even if the report fails.
    """
    from .pipeline import STREAM_SMOOTH_ERROR

    # Options that cannot go together are refused first, whatever the logs are.
    if stream and smooth:
        raise click.UsageError(STREAM_SMOOTH_ERROR)
    if stream and report_dir is not None:
        raise click.UsageError("--stream keeps no estimate in memory, so it cannot write a --report")
    if stream and (mcap_path is not None or rosbag_dir is not None):
        raise click.UsageError("--stream keeps no estimate in memory, so it cannot write --mcap or --rosbag")
    from .estimator.start import Start

    config = _load_config_checked(config_path)
    start = Start.parse(init, config)  # fail before reading any log
    if dask_address:
        from .executor import check_dask_address

        check_dask_address(dask_address)
    # What can be refused without the filter is refused before it is imported (numba alone takes
    # seconds to import): no log to run at all, or an optional extra that is not installed.
    _refuse_if_no_log_exists(logs, as_json)
    if mcap_path is not None or rosbag_dir is not None:
        from .io.rosbag import require_rosbags

        require_rosbags("--mcap" if mcap_path is not None else "--rosbag")
    from .executor import make_executor
    from .jsonutil import dumps
    from .io.atomic import output_folder
    from .io.estimates import check_distinct_outputs
    from .pipeline import RunOptions, check_run_outputs, exit_code, run_logs, write_run_report

    remote = bool(dask_address)
    options = RunOptions(config=config, start=start, covariance=covariance,
                         out_dir=None if no_write else (Path(os.path.abspath(out_dir)) if remote else out_dir),
                         stream=stream, keep=report_dir is not None, mcap=mcap_path, rosbag=rosbag_dir,
                         per_log_outputs=len(logs) > 1, smooth=smooth,
                         compress=compress)
    if options.out_dir is not None:
        output_folder(options.out_dir)
    check_distinct_outputs(logs, write_estimates=options.out_dir is not None, write_report=report_dir is not None)
    check_run_outputs(logs, options, report_dir)
    human = sys.stderr if as_json else sys.stdout
    results = []
    with make_executor(jobs, dask_address) as executor:
        paths = [Path(os.path.abspath(p)) if remote else p for p in logs]
        for result in run_logs(paths, options, executor, notify=_notice):
            results.append(result)
            _print_run_result(result, human, first=sum(r.ok for r in results) == 1)
    report_failed = False
    if report_dir is not None:
        try:
            index = write_run_report(results, report_dir, config, notify=_notice)
            human.write(f"report: {index}\n")
        except ArenalocError as exc:  # the results are not lost with the report
            _echo_err(f"arenaloc: error: {exc}")
            report_failed = True
    if as_json:
        click.echo(dumps([r.to_dict() for r in results]))
    code = max(exit_code(results), 2 if report_failed else 0)
    if code:
        sys.exit(code)


def _refuse_if_no_log_exists(logs: tuple[Path, ...], as_json: bool) -> None:
    """Exit 2 at once, with one error line per LOG (and ``--json``'s entries), when no LOG exists:
    the answer to a typo must not wait for the filter to be imported. With one LOG that exists,
    the others' errors come in order from the run, as any unreadable log's do."""
    import json

    from .errors import InputError

    if any(p.exists() or p.is_symlink() for p in logs):
        return
    entries = []
    for p in logs:
        error = str(InputError(p, "no such file"))
        _echo_err(f"arenaloc: error: {error}")
        entries.append({"log": p.stem, "path": str(p), "error": error, "internal": False})
    if as_json:
        click.echo(json.dumps(entries))
    sys.exit(2)


def _print_run_result(result, human, first: bool) -> None:  # noqa: ANN001 - RunResult, text stream
    """A run's warnings and error on stderr, its table row (after the header, for the first good one) on ``human``."""
    for warning in result.warnings:
        _warn(f"{result.path}: {warning}")
    if result.error is not None:
        # One bad log does not lose the others' results: report it, go on, fail at the end.
        if result.internal:
            _echo_err(f"arenaloc: internal error: {result.path}: {result.error} (set ARENALOC_DEBUG=1 for a traceback)")
        else:
            _echo_err(f"arenaloc: error: {result.error}")
        return
    if first:
        human.write(METRICS_HEADER + "\n")
    d = result.to_dict()
    human.write(_metrics_row(d) + "\n")
    for flag in result.flags:
        human.write(f"  inconsistent: {flag.line()}\n")
    if result.smoothed is not None:  # the smoother's figures under the filter's, its time in run_s
        human.write(_metrics_row({**d, **d["smoothed"], "log": "  smoothed"}) + "\n")
    human.flush()


@cli.command()
@click.argument("logs", nargs=-1, required=True, type=click.Path(path_type=Path))
@click.option("--estimates", "est_dir", type=click.Path(path_type=Path), default=Path("."), show_default=True,
              help="Folder holding <log>_estimated.mat from `arenaloc run` (and <log>_smoothed.mat from --smooth).")
@click.option("-o", "--out", "out_dir", type=click.Path(path_type=Path), default=Path("report"), show_default=True,
              help="Folder for the HTML report.")
@click.option("--config", "config_path", type=click.Path(path_type=Path), default=None,
              help="The config the estimates were made with (arena walls, ToF sensors).")
def report(logs: tuple[Path, ...], est_dir: Path, out_dir: Path, config_path: Path | None) -> None:
    """Rebuild the HTML report of `arenaloc run --report` from saved estimates of each LOG.

    Where <log>_smoothed.mat lies beside <log>_estimated.mat (`run --smooth`), the smoothed
    trajectory and its figures are shown beside the filter's.
    """
    from .pipeline import report_from_estimates

    config = _load_config_checked(config_path)
    click.echo(f"report: {report_from_estimates(logs, est_dir, out_dir, config, notify=_notice)}")


@cli.command()
@click.argument("logs", nargs=-1, required=True, type=click.Path(path_type=Path))
@click.option("-o", "--out", "out_path", type=click.Path(path_type=Path), default=Path("profile.toml"), show_default=True,
              help="Profile to write (TOML; load it with `run --config`).")
@click.option("--config", "config_path", type=click.Path(path_type=Path), default=None,
              help="Base config whose filter settings the profile keeps [default: the shipped profile].")
@click.option("--report", "report_dir", type=click.Path(path_type=Path), default=None,
              help="Write plots (Allan deviation, magnetometer ellipse, ToF residuals, stationary segments) and a summary page.")
@click.option("--json", "as_json", is_flag=True, help="Print every calibrated figure with its uncertainty as JSON to stdout.")
def calibrate(logs: tuple[Path, ...], out_path: Path, config_path: Path | None, report_dir: Path | None,
              as_json: bool) -> None:
    """Calibrate the sensors from LOGs (spin, stand still, drive; ground truth where there is some).

    Gyro axis, sign, bias, noise, scale and Allan deviation; accelerometer axes, biases and noise;
    magnetometer iron fit and whether it is usable; ToF mounting angles and lever arms, arena
    walls (a rectangle's; a mapped polygon of the base config is fitted against, not moved) and
    per-log heading offsets; stream rates and ToF lag. Writes a profile that keeps the base
    config's filter settings and replaces only sensor and geometry values.
    """
    from .jsonutil import dumps
    from .pipeline import calibrate_logs

    result = calibrate_logs(logs, out_path, _load_config_checked(config_path), report_dir, notify=_warn,
                            progress=_notice)
    human = sys.stderr if as_json else sys.stdout
    human.write(f"profile: {result.profile}\n")
    if result.report is not None:
        human.write(f"report: {result.report}\n")
    if result.report_error is not None:
        _echo_err(f"arenaloc: error: {result.report_error}")
    summary = result.to_dict()
    if as_json:
        click.echo(dumps(summary))
    _print_calibration(summary, human)  # with --json on stderr, as every command's table
    if result.report_error is not None:
        sys.exit(2)  # the figures are printed, the report is not written


def _axis_evidence(axis: dict) -> str:
    """What chose the gyro's yaw column: a correlation with ground truth, the turning seen without it, or nothing."""
    score, method = axis.get("score"), axis.get("method") or ""
    if not isinstance(score, (int, float)):  # None (NaN in the summary): the data cannot tell
        return "corr n/a"
    if method.startswith("correlation"):
        return f"corr {score:.2f}"
    # Without ground truth the score is the column's turning, in radians, not a correlation.
    return f"turned {score:.1f} rad, {score / (2 * 3.141592653589793):.1f} turns; no ground truth, sign from the base profile"


def _print_calibration(summary: dict, out) -> None:  # noqa: ANN001 - text stream
    """The headline calibrated figures, each with its uncertainty and source (all of them: --json)."""
    def fig(e: dict | None, fmt: str = ".6g", source: bool = True) -> str:
        if not e:
            return "-"
        if not isinstance(e.get("value"), (int, float)):  # NaN in the summary: the data cannot tell
            return f"- ({e.get('method') or 'not estimated'})"
        std = e.get("std")
        text = format(e["value"], fmt) + (f" +- {std:.2g}" if isinstance(std, (int, float)) and std else "")
        text = f"{text} {e.get('unit') or ''}"
        if e.get("at_bound"):
            text += " (at its fit's bound: the logs do not determine it)"
        return text + (f"  [{e.get('source', '')}]" if source else "")

    g, a, m, t = (summary.get(k) or {} for k in ("gyro", "accel", "mag", "tof"))
    w = out.write
    for key, label, needs in (("gyro", "gyro: ", "a still stretch or a log that turns"),
                              ("accel", "accel:", "a still stretch"),
                              ("mag", "mag:  ", "a log with ground truth turning two full turns, with magnetometer readings"),
                              ("tof", "ToF:  ", "a log with ground truth and ToF readings")):
        if not summary.get(key):
            w(f"{label} not calibrated (needs {needs}): kept from the base profile\n")
    if g:
        # Axes as the profile numbers them (gyro.axis = 0 is the board's first column).
        w(f"gyro:  yaw = {'+' if g['axis']['sign'] > 0 else '-'}axis {g['axis']['axis']} ({_axis_evidence(g['axis'])})\n")
        if (g["axis"].get("method") or "").startswith("not calibrated"):
            w(f"       axis {g['axis']['method']}\n")
        w(f"       bias {fig(g.get('bias_radps'))}\n       noise {fig(g.get('noise_radps'))}\n"
          f"       scale {fig(g.get('scale'))}\n")
        allan = g.get("allan") or {}
        if allan:
            w(f"       angle random walk {fig(allan.get('arw'))}\n"
              f"       bias instability {fig(allan.get('bias_instability'))}"
              + ("" if allan.get("bias_instability_reached") else " (upper bound: curve still falling)") + "\n")
    if a:
        for key in ("gravity_axis", "forward", "left"):
            e = a.get(key)
            if e:
                w(f"accel: {key.replace('_axis', '')} = {'+' if e['sign'] > 0 else '-'}axis {e['axis']}\n")
        w(f"       rest bias forward {fig(a.get('bias_forward_mps2'))}\n"
          f"       rest bias left {fig(a.get('bias_left_mps2'))}\n")
        if a.get("noise_driving_mps2"):
            w(f"       noise while driving {fig(a['noise_driving_mps2'])} (the profile's noise_mps2)\n")
        if a.get("mount_yaw_deg"):
            w(f"       mounted at {fig(a['mount_yaw_deg'])} in the rangefinders' frame (the profile's mount_yaw_deg)\n")
    turning = summary.get("turning") or {}
    if turning:
        w(f"motion: speed while turning {fig(turning.get('speed_mps'))} (the profile's "
          "process.turning_speed_std_mps)\n"
          f"        its correlation time {fig(turning.get('tau_s'), '.3g')} (the profile's "
          "process.turning_speed_tau_s)\n")
    if m:
        w(f"mag:   {m.get('verdict', '-')}\n")
    ranges = summary.get("ranges") or {}
    if t and ranges.get("applied"):
        w("ToF:   the geometry fit (angles, levers, walls; superseded below by the rangefinder fit, "
          "whose values go in the profile):\n")
    if t:
        for name, e in (t.get("angles_deg") or {}).items():
            lx, ly = (t.get("lever_x_m") or {}).get(name), (t.get("lever_y_m") or {}).get(name)
            w(f"ToF:   {name} angle {fig(e, '.2f', False)}; lever x {fig(lx, '.4f', False)};"
              f" lever y {fig(ly, '.4f', False)}\n")
        walls = t.get("walls_m") or {}
        if walls:
            w("       walls " + ", ".join(f"{k} {v['value']:+.4f}" for k, v in walls.items()) + " m"
              f"  [{next(iter(walls.values())).get('source', '')}]\n")
        before = {r["log"]: r["median_abs_m"] for r in t.get("residuals_before") or []}
        for r in t.get("residuals_after") or []:
            w(f"       {r['log']:<16} median |residual| {before.get(r['log'], float('nan')) * 100:5.2f} cm nominal"
              f" -> {r['median_abs_m'] * 100:5.2f} cm fitted\n")
        if t.get("signal_threshold_verdict"):
            w(f"       signal threshold: {t['signal_threshold_verdict']}"
              + (" (not written: the rangefinder fit below models the readings)" if ranges.get("applied") else "")
              + "\n")
    if ranges:
        w("ranges: the rangefinders as they read ("
          + ("these values go in the profile" if ranges.get("applied") else
             "not in the profile: the logs do not determine them, the base profile's are kept") + "):\n")
        for line in ranges.get("findings") or []:
            w(f"       {line}\n")
        for why in ranges.get("undetermined") or []:
            w(f"       not determined: {why}\n")


@cli.command()
@click.argument("logs", nargs=-1, required=True, type=click.Path(path_type=Path))
@click.option("--trials", default=80, show_default=True, type=click.IntRange(min=1),
              help="Finished trials (complete or pruned) the study should have; per fold with --cv.")
@click.option("--storage", default=None, metavar="URL",
              help="Optuna storage URL (sqlite:///file.db, postgresql://..., or 'memory' for none) "
                   "[default: sqlite:///arenaloc_tune.db next to -o].")
@click.option("--study", "study_name", default="arenaloc", show_default=True,
              help="Study name in the storage (folds: NAME.loo.<log>).")
@click.option("--resume", is_flag=True,
              help="Continue the study: run only the trials missing to reach --trials; finished ones are kept.")
@click.option("--params", "params_path", type=click.Path(path_type=Path), default=None,
              help="TOML search space replacing the default one (see README, 'Tuning').")
@click.option("--config", "config_path", type=click.Path(path_type=Path), default=None,
              help="Base config (TOML merged over the shipped profile) whose values the search changes.")
@click.option("-o", "--out", "out_path", type=click.Path(path_type=Path), default=Path("tuned.toml"), show_default=True,
              help="Tuned configuration (TOML; load it with `run --config`), the best one on all LOGs.")
@click.option("--report", "report_dir", type=click.Path(path_type=Path), default=None,
              help="Write plots (history, importances, best vs default per log) and index.html into this folder.")
@click.option("--cv", type=click.Choice(["none", "leave-one-out"]), default="none", show_default=True,
              help="Also, for each log, tune on the others (same --trials) and score the held-out log.")
@click.option("--jobs", default=1, show_default=True, type=click.IntRange(min=1, max=MAX_JOBS),
              help="Score each trial's logs in this many local worker processes (same results as 1).")
@click.option("--dask", "dask_address", default=None, metavar="ADDRESS",
              help="Score each trial's logs as tasks on the dask.distributed scheduler at ADDRESS (same results).")
@click.option("--seed", default=0, show_default=True, help="Seed of the TPE sampler (same seed, same trials).")
@click.option("--tolerance", default=0.0, show_default=True, type=Number(0.0, 1.0, max_open=True),
              help="Write the trial closest to the base config among those within this fraction of the lowest "
                   "objective (0: the lowest).")
@click.option("--robust", "robust_weight", default=0.0, show_default=True, type=Number(min=0.0),
              help="Add this weight times the mean position RMSE of each log run with half its ToF readings dropped "
                   "(twice the work per trial; see README).")
@click.option("--json", "as_json", is_flag=True, help="Print one JSON object to stdout (text goes to stderr, no progress bar).")
def tune(logs: tuple[Path, ...], trials: int, storage: str | None, study_name: str, resume: bool,
         params_path: Path | None, config_path: Path | None, out_path: Path, report_dir: Path | None, cv: str,
         jobs: int, dask_address: str | None, seed: int, tolerance: float, robust_weight: float,
         as_json: bool) -> None:
    """Tune the filter settings on LOGs with ground truth (Optuna TPE), write the best config.

    The objective (all LOGs at once, lower is better): mean position RMSE + 0.5 * worst position
    RMSE + 0.005 m/deg * mean yaw RMSE; a trial with a non-finite result or a log over 1 m
    fails, and hopeless trials are pruned after each log. Trial 0 is the base config; the
    config written is the lowest trial's (with --tolerance: the one closest to the base among
    those within that fraction of the lowest). The study is kept in --storage as it goes: after a crash, the same command with
    --resume loses no finished trial.
    """
    from .executor import make_executor
    from .jsonutil import dumps
    from .pipeline import tune_logs

    human = sys.stderr if as_json else sys.stdout

    def say(line: str) -> None:
        human.write(line + "\n")
        human.flush()

    with make_executor(jobs, dask_address) as executor:
        run = tune_logs(logs, _load_config_checked(config_path), out_path, trials=trials, storage=storage,
                        study_name=study_name, params_path=params_path, resume=resume, report_dir=report_dir,
                        leave_one_out=cv == "leave-one-out", executor=executor, seed=seed, tolerance=tolerance,
                        robust_weight=robust_weight, progress=not as_json, notify=say,
                        on_result=lambda r: _print_tune(r, human), on_folds=lambda f: _print_folds(f, human))
    if run.output is not None:
        human.write(f"tuned config: {run.output}\n")
    if run.report is not None:
        human.write(f"report: {run.report}\n")
    if run.error is not None:
        _echo_err(f"arenaloc: error: {run.error}")
    if as_json:
        click.echo(dumps(run.to_dict()))
    if run.error is not None:
        sys.exit(2)  # the study is in the storage and the result printed; an output is missing


def _print_tune(result, out) -> None:  # noqa: ANN001 - TuneResult, text stream
    c = result.counts
    w = out.write
    rate = f", {result.trials_per_s:.2f} trials/s" if result.new_trials else ""
    w(f"study {result.study_name}: {c['finished']} trials finished ({c['complete']} complete, {c['pruned']} pruned"
      + (f", {c['failed']} failed" if c["failed"] else "") + f"), {result.new_trials} new{rate}\n")
    w(f"best trial #{result.best_number}: objective {result.best_value:.6f} m (base config {result.base_value:.6f} m"
      + (f"; lowest #{result.lowest_number} {result.lowest_value:.6f} m, chosen as the closest to the base within"
         f" {result.tolerance:.1%} of it" if result.tolerance else "") + ")\n")
    for p in result.space:
        w(f"  {p.key:<34} {result.base_params.get(p.key, float('nan')):>11.5g} -> "
          f"{result.best_params.get(p.key, float('nan')):.5g}\n")
    w(f"  {'log':<16} {'base_rmse_m':>11} {'tuned_rmse_m':>12} {'base_yaw':>9} {'tuned_yaw':>9}"
      + (f" {'base_drop50':>11} {'tuned_drop50':>12}" if result.robust_weight else "") + "\n")
    for i, (b, t) in enumerate(zip(result.base_scores, result.best_scores)):
        extra = ""
        if result.robust_weight and i < len(result.base_faulted) and i < len(result.best_faulted):
            extra = f" {result.base_faulted[i].position_rmse_m:>11.5f} {result.best_faulted[i].position_rmse_m:>12.5f}"
        w(f"  {b.log:<16} {b.position_rmse_m:>11.5f} {t.position_rmse_m:>12.5f} {b.yaw_rmse_deg:>9.3f}"
          f" {t.yaw_rmse_deg:>9.3f}{extra}\n")
    out.flush()


def _print_folds(folds: list, out) -> None:  # noqa: ANN001 - text stream
    w = out.write
    w("leave-one-out: tuned on the other logs, scored on the held-out one (position RMSE, m)\n")
    w(f"  {'held_out':<16} {'train_tuned':>11} {'train_base':>10} {'test_tuned':>10} {'test_base':>9} {'ratio':>6}\n")
    for f in folds:
        w(f"  {f.held_out:<16} {f.train_position_rmse_m:>11.5f} {f.default_train_position_rmse_m:>10.5f}"
          f" {f.test.position_rmse_m:>10.5f} {f.default_test.position_rmse_m:>9.5f} {f.test_ratio:>6.3f}\n")
    out.flush()


@cli.command()
@click.option("--data", "data_dir", type=click.Path(path_type=Path), default=None,
              help="Folder of real logs (*.mat) to time as well [default: $ARENALOC_DATA or ../shared/data].")
@click.option("--repeats", default=5, show_default=True, type=click.IntRange(min=1), help="Timed repeats of the compiled runner per log (median).")
@click.option("--json", "as_json", is_flag=True, help="Print one JSON object to stdout (text goes to stderr).")
@click.option("--faults", is_flag=True, help="Instead: position RMSE of each real task log clean and with faults injected.")
@click.option("--long-hours", default=1.0, show_default=True,
              help="Also simulate a circuit log this long (at least 0.03 h: its laps) and measure the peak memory of a full-covariance run (0: skip).")
@click.option("--draws", default=5, show_default=True, type=click.IntRange(min=1),
              help="With --faults: random draws of each random fault (figures are medians over them).")
@click.option("--config", "config_path", type=click.Path(path_type=Path), default=None,
              help="With --faults: the profile to run the logs with (TOML merged over the shipped one), "
                   "e.g. one calibrated from measured ranges.")
@click.option("--live", "live_loop", is_flag=True,
              help="Instead: `arenaloc live` on loopback UDP (task1_1 at 1x, task2_1 as fast as possible): "
                   "arrival-to-pose latency, real-time factor, readings/s without backlog, cost of a rewind.")
def bench(data_dir: Path | None, repeats: int, as_json: bool, faults: bool, long_hours: float, draws: int,
          config_path: Path | None, live_loop: bool) -> None:
    """Throughput and latency of the compiled filter vs the reference and a FilterPy baseline.

    Times, in this one process: the compiled batch runner (median of --repeats), the streaming
    API called per reading from Python (median and 99th percentile latency), the dense reference
    filter, and the same filter written with FilterPy (needs `pip install arenaloc[bench]`).

    With --faults: each real task log is run clean and with each fault injected (50% of ToF
    readings dropped; all ToF silent for 3 s mid-run; 5% of ToF readings replaced by uniform
    0.05-4 m; gyro bias step +0.02 rad/s halfway; accelerometer spikes; timestamp jitter +-2 ms;
    and a kidnap: halfway, the filter's pose moved 0.5 m and turned 60 degrees), reporting RMSE
    clean vs faulted and the time to get back within 5 cm after the blackout and after the kidnap
    (with how many relocalizations reset the filter or were ambiguous), and for how many seconds
    the filter was lost while confident: more than 0.3 m off, its 3-sigma short of the error and
    no divergence reported (the worst draw; the kidnap is not counted, since no filter can know).
    Random faults are drawn --draws times: median ratio, and the worst draw.
    """
    from .jsonutil import dumps
    from .pipeline import bench_faults, bench_throughput

    human = sys.stderr if as_json else sys.stdout
    if live_loop:
        from .pipeline import bench_live

        r = bench_live(data_dir, notify=lambda line: (human.write(line + "\n"), human.flush()))
        _print_live_bench(r, human)
        if as_json:
            click.echo(dumps(r.to_dict()))
        return
    if faults:
        human.write(f"random faults: median over {draws} draws (worst draw in brackets)\n")
        human.write(f"{'log':<10} {'fault':<22} {'clean_m':>8} {'faulted_m':>9} {'ratio':>6} {'finite':>6}"
                    f" {'lost_sure_s':>11} {'blackout_max_m':>14} {'back_in_5cm_s':>13}\n")
        config = _load_config_checked(config_path) if config_path is not None else None
        rows = bench_faults(data_dir, draws, on_row=lambda r: _print_fault_row(r, human), config=config)
        if as_json:
            from dataclasses import asdict

            click.echo(dumps([asdict(r) for r in rows]))
        return
    human.write(f"{'log':<16} {'rows':>7} {'compiled/s':>11} {'x_realtime':>10} {'stream/s':>9} {'lat_med_us':>10}"
                f" {'lat_p99_us':>10} {'reference/s':>11} {'filterpy/s':>10} {'vs_fpy':>7}\n")

    def say(line: str) -> None:
        human.write(line + "\n")
        human.flush()

    result = bench_throughput(data_dir, repeats, long_hours, on_log=lambda r: _print_bench_row(r, human), notify=say)
    if result.long_log_hours:
        human.write(f"{result.long_log_hours:g} h log: {result.long_log_samples:,} rows, full covariance: peak memory "
                    f"of the run {result.long_log_peak_memory_mb:,.0f} MB (estimate "
                    f"{result.long_log_samples * 72 * 8 / 1e6:,.0f} MB of it), {result.long_log_samples_per_s:,.0f} rows/s\n")
    compiled = result.compiled_samples_per_s
    human.write(f"overall: compiled {compiled:,.0f} rows/s ({compiled / 200:,.0f}x real time)"
                + (f", {result.speedup_vs_filterpy:.0f}x FilterPy" if result.filterpy_samples_per_s else "")
                + (f", {result.speedup_vs_reference:.0f}x reference" if result.reference_samples_per_s else "")
                + (f"; covariance none {result.compiled_none_samples_per_s:,.0f} rows/s ({result.none_vs_full:.2f}x full)"
                   if result.compiled_none_samples_per_s else "")
                + f"; streaming latency median {result.streaming_latency_median_us:.1f} us,"
                  f" p99 {result.streaming_latency_p99_us:.1f} us; peak memory {result.peak_memory_mb:.1f} MB\n")
    for note in result.notes:
        human.write(f"note: {note}\n")
    if as_json:
        click.echo(dumps(result.to_dict()))


def _print_live_bench(r, out) -> None:  # noqa: ANN001 - LiveBenchResult, text stream
    rt = r.realtime
    out.write(f"1x UDP replay of {r.realtime_log}: {rt.received}/{rt.sent} lines, arrival-to-pose latency "
              f"median {rt.latency_median_ms:.3f} ms, p99 {rt.latency_p99_ms:.3f} ms, max {rt.latency_max_ms:.3f} ms\n")
    out.write(f"in-process replay of {r.fast_log} at speed=inf: {r.inprocess_lines} lines in {r.inprocess_wall_s:.3f} s "
              f"wall, {r.inprocess_cpu_s:.3f} s CPU (medians of 3): {r.realtime_factor_wall:.1f}x real time by wall "
              f"clock, {r.realtime_factor_cpu:.1f}x per CPU-second\n")
    for u in r.fast:
        out.write(f"UDP at {u.speed:g}x ({r.fast_log}): {u.sent_per_s:,.0f} readings/s sent ({u.offered_per_s:,.0f} asked), "
                  f"{u.received}/{u.sent} lines received, last pose {u.drain_ms:.1f} ms after the last line; "
                  f"lag behind the send schedule: first tenth {u.lag_first_ms:.1f} ms, last tenth {u.lag_last_ms:.1f} ms; "
                  f"{'BACKLOG' if u.backlog else 'no backlog'}\n")
    out.write(f"sustained without backlog: {r.sustained_readings_per_s:,.0f} readings/s\n")
    c = r.rewind_us
    out.write(f"add a reading ({r.fast_log}, 0.5 s history): in order {c['in order']:.1f} us; 50 ms late "
              f"{c['50 ms late']:.0f} us ({c['50 ms late replayed']:.0f} re-applied); 200 ms late "
              f"{c['200 ms late']:.0f} us ({c['200 ms late replayed']:.0f} re-applied); "
              f"plain Estimator update {c['plain update']:.1f} us\n")
    out.flush()


def _print_bench_row(r, human) -> None:  # noqa: ANN001 - LogBench, text stream
    fp = f"{r.filterpy_samples_per_s:>10.0f} {r.compiled_samples_per_s / r.filterpy_samples_per_s:>6.0f}x" \
        if r.filterpy_samples_per_s else f"{'-':>10} {'-':>7}"
    human.write(f"{r.log:<16} {r.samples:>7} {r.compiled_samples_per_s:>11.0f} {r.compiled_samples_per_s / 200:>10.0f}"
                f" {r.streaming_samples_per_s:>9.0f} {r.streaming_latency_median_us:>10.1f}"
                f" {r.streaming_latency_p99_us:>10.1f} {r.reference_samples_per_s:>11.0f} {fp}\n")
    human.flush()


def _print_fault_row(r, human) -> None:  # noqa: ANN001 - FaultResult, text stream
    if r.relocalizations is not None:  # the kidnap
        extra = (f" {'-':>14} {r.recovery_s:>13.2f}  (relocalized {r.relocalizations}, ambiguous "
                 f"{r.ambiguous_relocalizations}, true pose among hypotheses: {r.true_pose_among_hypotheses})")
    elif r.recovery_s is not None:
        extra = f" {r.max_error_during_blackout_m:>14.3f} {r.recovery_s:>13.2f}"
    else:
        extra = f"  (worst {max(r.draw_ratios):.2f})" if r.draw_ratios else ""
    sure = "-" if r.fault == "kidnap" else f"{r.overconfident_s:.2f}"
    human.write(f"{r.log:<10} {r.fault:<22} {r.clean_position_rmse_m:>8.4f} {r.position_rmse_m:>9.4f}"
                f" {r.ratio:>6.2f} {str(r.finite):>6} {sure:>11}{extra}\n")
    human.flush()


@cli.command()
@click.argument("scenario")
@click.option("-o", "--out", "out_path", type=click.Path(path_type=Path), default=None,
              help="Output file, .csv or .mat (plain struct of Simulink signals) [default: sim_<scenario>_s<seed>.csv].")
@click.option("--seed", default=0, show_default=True, help="Random seed (the same seed gives the same log).")
@click.option("--duration", "duration_s", type=Number(min=0.0, min_open=True, max=7 * 24 * 3600.0), default=None,
              help="Length in seconds, at most a week (default: the scenario's own).")
@click.option("--holes", is_flag=True, help="Put holes in the walls, through which a beam sees an outer wall.")
@click.option("--config", "config_path", type=click.Path(path_type=Path), default=None,
              help="Rehearse this robot: its rangefinders (names, poses, noise) and arena (outline, obstacles) "
                   "from the config; scenario 'tour' drives anywhere in a polygon arena.")
def simulate(scenario: str, out_path: Path | None, seed: int, duration_s: float | None, holes: bool,
             config_path: Path | None) -> None:
    """Simulate a run of SCENARIO (circuit, straight, spin, random, still, tour, vibrating_stop) and write it as a log."""
    from .config import load_config
    from .pipeline import simulate_log

    config = load_config(config_path) if config_path is not None else None
    r = simulate_log(scenario, out_path, seed=seed, duration_s=duration_s, holes=holes, config=config)
    click.echo(f"{r.path}: {r.samples} rows, {r.duration_s:.1f} s of {scenario} (seed {seed})")


@cli.command()
@click.option("--out", "out_dir", type=click.Path(path_type=Path), default=Path("demo_out"), show_default=True,
              help="Folder for the simulated log, the estimates and the report.")
@click.option("--seed", default=0, show_default=True, help="Seed of the simulated circuit.")
def demo(out_dir: Path, seed: int) -> None:
    """Simulate a circuit, estimate it, evaluate against the exact truth, write the report."""
    from .pipeline import demo as run_demo

    r = run_demo(out_dir, seed, notify=click.echo)
    a = r.accuracy
    click.echo(f"\n{r.log}: {r.samples} rows, {r.duration_s:.1f} s; filter time {r.runtime_s * 1e3:.1f} ms")
    click.echo(f"  position RMSE {a.position_rmse_m:.4f} m, yaw RMSE {a.yaw_rmse_deg:.2f} deg, "
               f"max error {a.max_position_error_m:.3f} m, final error {a.final_position_error_m:.3f} m")
    click.echo(f"  NEES mean {r.nees_mean:.2f} (3 if consistent); RPE over 1 s {r.rpe_translation_rmse_m:.4f} m")
    stem = r.estimates[0].rsplit(".", 1)[0] if r.estimates else ""
    click.echo(f"\nlog:       {r.log_path}\nestimates: {stem}.mat / .csv / .tum\nreport:    {r.report}")
    click.echo(f"next: arenaloc run {r.log_path} --report {out_dir / 'report_again'}")


#: What an option's value looks like when it is really the next option (``-o``, ``--json``), not a
#: negative number (``--init -0.5,0,90``).
_LOOKS_LIKE_OPTION = re.compile(r"^--?[A-Za-z]")


def _refuse_option_like(ctx: click.Context, param: click.Parameter, value):  # noqa: ANN001, ANN202
    """Refuse ``--report -o``: click would take ``-o`` as the folder and the real folder as a LOG."""
    if isinstance(value, str) or isinstance(value, os.PathLike):
        text = os.fspath(value)
        if _LOOKS_LIKE_OPTION.match(text):
            raise click.UsageError(f"option {param.opts[-1]} needs a value, got the option {text!r} "
                                   f"(a file or folder whose name starts with '-': write ./{text})", ctx)
    return value


def _guard_option_values(group: click.Group) -> None:
    """Give every option that takes a value (of every command) the check :func:`_refuse_option_like`."""
    for command in group.commands.values():
        for param in command.params:
            if isinstance(param, click.Option) and not param.is_flag and param.callback is None \
                    and not param.hidden and param.name not in ("help", "version"):
                param.callback = _refuse_option_like


_guard_option_values(cli)


def _terminated(signum: int, frame: object) -> None:
    raise Terminated(signum)


class Terminated(BaseException):
    """SIGTERM, raised where the program was, so that outputs being written are abandoned cleanly
    (temporary files removed, previous files kept) and worker processes stopped."""


def main() -> None:
    """Entry point: run the CLI, turning known errors into one line on stderr."""
    import signal
    import warnings

    signal.signal(signal.SIGTERM, _terminated)
    if not os.environ.get("ARENALOC_DEBUG"):
        # numpy's "invalid value encountered in ..." lines say nothing a user can act on: every
        # degradation of the input is one "arenaloc: warning" line from check_log.
        warnings.simplefilter("ignore", RuntimeWarning)
    try:
        cli.main(standalone_mode=False)
    except click.exceptions.Abort:
        _echo_err("arenaloc: aborted")
        sys.exit(130)
    except click.ClickException as exc:
        # One line, as every other error: the usage text is one `--help` away.
        _echo_err(f"arenaloc: error: {exc.format_message()}")
        sys.exit(exc.exit_code)
    except ArenalocError as exc:
        _echo_err(f"arenaloc: error: {exc}")
        sys.exit(2)
    except KeyboardInterrupt:
        _echo_err("arenaloc: interrupted")
        sys.exit(130)
    except Terminated:
        _echo_err("arenaloc: terminated")
        sys.exit(143)
    except Exception as exc:  # noqa: BLE001 - the contract is: no traceback for users
        if os.environ.get("ARENALOC_DEBUG"):
            raise
        # Name what the command was given: a bug met on one of its files is found again with it.
        given = " ".join(sys.argv[1:])
        _echo_err(f"arenaloc: internal error: in `arenaloc {given}`: {type(exc).__name__}: {exc} "
                  "(set ARENALOC_DEBUG=1 for a traceback)")
        sys.exit(70)


if __name__ == "__main__":
    main()


# --- live localization (`arenaloc live`, `arenaloc send`): thin wrappers over arenaloc.live ---

@cli.command()
@click.option("--source", "source", required=True, metavar="SPEC",
              help="Where readings come from: - (stdin), udp://HOST:PORT (bind), tcp://HOST:PORT (listen), "
                   "serial:///dev/PORT?baud=B, or replay:LOG?speed=F (F times real time; inf: as fast as possible).")
@click.option("--record", "record_dir", type=click.Path(path_type=Path), default=None,
              help="Folder for the recording: recording.csv (a log `arenaloc run` reads) and estimates.csv, "
                   "flushed as they grow, written atomically at the end (also on Ctrl-C / SIGTERM).")
@click.option("--history", "history_s", default=0.5, show_default=True, type=Number(min=0.0),
              help="Seconds a reading may arrive late and still be applied at its own time (the filter "
                   "rewinds); older ones are counted as 'too late'.")
@click.option("--rate", "rate_hz", default=None, type=Number(min=0.0, min_open=True),
              help="Emit the pose at this rate [Hz], predicted to now, instead of after every reading.")
@click.option("--lag", "lag_s", default=0.0, show_default=True, type=Number(min=0.0),
              help="Emit the pose this many seconds behind the newest reading, so that readings up to that "
                   "late are already in it (at most --history; not with --rate).")
@click.option("--out", "out", default="-", show_default=True, metavar="-|udp://H:P",
              help="Where pose, health and summary records go, one JSON object per line (or datagram).")
@click.option("--init", "init", default="wire", show_default=True,
              help="Start pose: wire (the stream's pose message; a replay sends the one `arenaloc run` "
                   "would choose) or X,Y,YAW (metres, metres, degrees).")
@click.option("--config", "config_path", type=click.Path(path_type=Path), default=None,
              help="TOML config merged over the shipped profile.")
@click.option("--silent-after", "silent_after_s", default=0.5, show_default=True, type=Number(min=0.0),
              help="Report a sensor silent after this many seconds without a reading.")
@click.option("--status", "status_s", default=5.0, show_default=True, type=Number(min=0.0),
              help="Seconds between status lines on stderr (0: none).")
@click.option("--foxglove", "foxglove", is_flag=False, flag_value="127.0.0.1:8765", default=None, metavar="[HOST:PORT]",
              help="Also serve the poses to Foxglove over WebSocket (channel /arenaloc/pose) on HOST:PORT "
                   "[127.0.0.1:8765 when given alone]; needs arenaloc[ros].")
def live(source: str, record_dir: Path | None, history_s: float, rate_hz: float | None, lag_s: float, out: str, init: str,
         config_path: Path | None, silent_after_s: float, status_s: float, foxglove: str | None) -> None:
    """Localize live from a robot's stream of readings (protocol: docs/live_protocol.md).

    Invalid lines are counted by reason, never fatal; the run ends at the end of the source or on
    Ctrl-C / SIGTERM, and the last output record is the summary.
    """
    from .config import load_config
    from .estimator.start import Start, StartKind
    from .io.foxglove_live import parse_host_port, require_foxglove
    from .live.options import LiveOptions
    from .live.session import check_outputs
    from .live.sources import start_reading

    # Every option is checked first (none of these checks imports the filter): a mistake is the
    # one line said, before the source is opened.
    config = load_config(config_path)
    fox = parse_host_port(foxglove) if foxglove is not None else None
    if fox is not None:
        require_foxglove()
    options = LiveOptions(history_s=history_s, rate_hz=rate_hz, lag_s=lag_s, silent_after_s=silent_after_s,
                          status_every_s=status_s)
    if init != "wire":
        given = Start.parse(init, config)  # checked against the arena's walls and obstacles
        if given.kind is not StartKind.POSE:
            raise click.UsageError(f"--init {init!r}: live starts at the robot's `pose` line (wire) or at X,Y,YAW "
                                   "(metres, metres, degrees)")
        options = replace(options, start=(*given.pose_m_rad, 0.0))
    check_outputs(out, record_dir)
    # The source next, before the filter is even imported: a robot that starts sending with us
    # loses nothing (what arrives is kept until the filter is ready).
    src = start_reading(source, config, status=sys.stderr)
    try:
        from .live.session import live_session
    except BaseException:
        src.close()
        raise
    s = live_session(src, config, options, out, record_dir, status=sys.stderr, foxglove=fox)
    if not s.poses and s.not_applied.get("before start pose"):
        _warn("no start pose came, so no reading was applied: the robot must send a `pose` line first "
              "(docs/live_protocol.md), or give --init X,Y,YAW")
    bad = ", ".join(f"{n} {r}" for r, n in s.invalid.items()) or "none"
    lat = f"; latency median {s.latency_ms['median']:.3f} ms, p99 {s.latency_ms['p99']:.3f} ms" if s.latency_ms else ""
    _echo_err(f"live: {s.ended} after {s.wall_s:.1f} s: {s.lines} lines, {s.poses} poses, {s.rewinds} rewinds, "
              f"invalid: {bad}, not applied: {dict(s.not_applied) or 'none'}{lat}")
    if s.recording is not None and s.recording.log_path is not None:
        _echo_err(f"live: recording {s.recording.log_path} ({s.recording.messages} messages), "
                  f"estimates {s.recording.estimates_path}")


@cli.command()
@click.argument("log", type=click.Path(path_type=Path))
@click.option("--to", "to", required=True, metavar="udp://H:P|tcp://H:P|-", help="Where to send the lines.")
@click.option("--speed", default=1.0, show_default=True, type=Number(min=0.0, min_open=True, inf_ok=True),
              help="Times real time (inf: as fast as possible).")
@click.option("--delay-tof", "delay_tof_ms", default=0.0, show_default=True, type=Number(min=0.0),
              help="Hold each ToF reading back by a uniform random 0..MS milliseconds (timestamps unchanged).")
@click.option("--drop", default=0.0, show_default=True, type=Number(0.0, 1.0, max_open=True),
              help="Probability of losing each reading or ground-truth row (never the start pose).")
@click.option("--seed", default=0, show_default=True, help="Seed of the delays and losses.")
@click.option("--no-truth", is_flag=True, help="Do not send the log's ground truth (gt messages).")
@click.option("--init", "init", default="gt", show_default=True,
              help="Start pose sent first, chosen as `arenaloc run --init` chooses it (gt, blind or X,Y,YAW).")
@click.option("--config", "config_path", type=click.Path(path_type=Path), default=None,
              help="TOML config merged over the shipped profile (the ToF stream names, the start search).")
def send(log: Path, to: str, speed: float, delay_tof_ms: float, drop: float, seed: int, no_truth: bool,
         init: str, config_path: Path | None) -> None:
    """Play LOG as a robot would, in the live protocol (for `arenaloc live`, tests and rehearsal)."""
    from .config import load_config
    from .live.send import DRAIN_TIMEOUT_S, send_log

    s = send_log(log, to, load_config(config_path), speed, delay_tof_ms, drop, seed, init, truth=not no_truth)
    _echo_err(f"send: {s.sent} lines to {s.to} in {s.wall_s:.3f} s ({s.dropped} dropped, {s.delayed} ToF delayed)")
    if s.delivered is False:
        _warn(f"{s.to} did not close the connection within {DRAIN_TIMEOUT_S:g} s of the last line: it may not have "
              "read them all")
