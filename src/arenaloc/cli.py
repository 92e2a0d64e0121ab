"""The `arenaloc` command line.

Heavy modules (numba, matplotlib, mat-io) are imported inside the commands that need them so
that ``arenaloc --help`` and small commands start quickly.
"""

from __future__ import annotations

import os
import sys
from pathlib import Path

import click
import numpy as np

from .errors import ArenalocError


def _echo_err(msg: str) -> None:
    click.echo(msg, err=True)


def _load_checked(path: Path, valid_status: tuple[int, ...] = (0,)):  # noqa: ANN202 - SensorLog
    """Read a log, print its warnings (one line each, naming the file) and return it."""
    from .io import load_log
    from .validation import check_log

    log = load_log(path)
    for warning in check_log(log, valid_status):
        _echo_err(f"arenaloc: warning: {path}: {warning}")
    return log


def _load_config_checked(path: Path | None):  # noqa: ANN202 - EstimatorConfig
    """The config (shipped profile, ``path`` merged over it); a warning line per implausible setting."""
    from .config import implausible_settings, load_config

    config = load_config(path)
    for warning in implausible_settings(config):
        _echo_err(f"arenaloc: warning: {path if path is not None else 'the shipped profile'}: {warning}")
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
            w(f"  {'':<9} range status histogram {{{hist}}}; rows with any change"
              f" {s.any_change_rate_hz or 0:.2f} Hz (ambient/signal update between distances)\n")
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


#: More worker processes than this is a typo, not a machine (each one is a Python process).
MAX_JOBS = 1024


@click.group(context_settings={"help_option_names": ["-h", "--help"]})
@click.version_option(package_name="arenaloc")
def cli() -> None:
    """arenaloc: 2D localization of a ground robot in a walled arena (IMU + ToF EKF)."""


@cli.command()
@click.argument("logs", nargs=-1, required=True, type=click.Path(path_type=Path))
@click.option("--json", "as_json", is_flag=True, help="Print one JSON array (one object per log) to stdout.")
def inspect(logs: tuple[Path, ...], as_json: bool) -> None:
    """Show the streams of each LOG: readings, true rates, gaps, ranges, ground-truth quality.

    A LOG that cannot be read gets one error line and the others are still shown; the exit code
    is then 2 (70 for an internal error).
    """
    from .inspection import summarize_log
    from .jsonutil import dumps

    summaries = []
    failed = 0
    for p in logs:
        # One unreadable log does not hide the others: its error line, then the next log.
        try:
            summary = summarize_log(_load_checked(p))
        except ArenalocError as exc:
            _echo_err(f"arenaloc: error: {exc}")
            failed = max(failed, 2)
            continue
        except Exception as exc:  # noqa: BLE001 - as run: a bug on one log names it and loses no other
            if os.environ.get("ARENALOC_DEBUG"):
                raise
            _echo_err(f"arenaloc: internal error: {p}: {type(exc).__name__}: {exc} (set ARENALOC_DEBUG=1 for a traceback)")
            failed = 70
            continue
        summaries.append(summary)
        if not as_json:
            _print_summary(summary, sys.stdout)
            sys.stdout.flush()
    if as_json:
        click.echo(dumps([s.to_dict() for s in summaries]))
    if failed:
        sys.exit(failed)


def _metrics_row(result: dict) -> str:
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
              help="Start pose: gt (first valid ground truth), blind (search from ToF readings) or X,Y,YAW (m, m, deg).")
@click.option("--json", "as_json", is_flag=True, help="Print one JSON array of per-log metrics to stdout.")
@click.option("--covariance", type=click.Choice(["full", "diag", "none"]), default="full", show_default=True,
              help="Covariance kept per row: 8x8, its diagonal, or none (memory for long logs).")
@click.option("--no-write", is_flag=True, help="Do not write estimate files (metrics only).")
@click.option("--report", "report_dir", type=click.Path(path_type=Path), default=None,
              help="Write an HTML report (one page per log and index.html) into this folder.")
@click.option("--stream", is_flag=True,
              help="Bounded memory for long logs: write the CSV and TUM files chunk by chunk (no .mat, no report).")
@click.option("--jobs", default=1, show_default=True, type=click.IntRange(min=1, max=MAX_JOBS),
              help="Run the logs in this many local worker processes (1: in this process). Output order is kept.")
@click.option("--dask", "dask_address", default=None, metavar="ADDRESS",
              help="Run each log as a task on the dask.distributed scheduler at ADDRESS (e.g. tcp://127.0.0.1:8786); "
                   "workers must see the logs and the output folder at the same paths.")
def run(logs: tuple[Path, ...], out_dir: Path, config_path: Path | None, init: str, as_json: bool,
        covariance: str, no_write: bool, report_dir: Path | None, stream: bool, jobs: int,
        dask_address: str | None) -> None:
    """Estimate the trajectory of each LOG; write estimates, print accuracy where there is ground truth.

    Writes <log>_estimated.mat (X_Est N x 8, P_Est 8 x 8 x N, t), <log>_estimated.csv (states and
    their standard deviations) and <log>_estimated.tum (TUM trajectory) on the log's 200 Hz timebase.
    Warns once per stretch where the filter was diverging (its ToF innovations far above their
    variance for over a second; see the [health] config section), and if its covariance ever
    needed repair (numerical trouble; never on the real logs). A LOG that cannot be read or
    run gets one error line and the others still run; the exit code is then 2
    (70 for an internal error).

    Every file is written to a temporary file beside it and renamed into place: an interrupted
    or failed run leaves the previous file whole. Outputs are named by the LOG's file name, so
    two LOGs with the same name (a/task.mat, b/task.mat; x.csv, x.mat) are refused before
    either runs. With --report, the metrics (and --json) are printed even if the report fails.
    """
    from .io.atomic import output_folder
    from .io.estimates import check_distinct_outputs
    from .jsonutil import dumps
    from .tuning.executor import make_executor

    if stream and report_dir is not None:
        raise click.UsageError("--stream keeps no estimate in memory, so it cannot write a --report")
    config = _load_config_checked(config_path)
    if init not in ("gt", "blind"):
        from .estimator.init import parse_pose

        parse_pose(init, config.arena)  # fail before reading any log
    if not no_write:
        output_folder(out_dir)
    check_distinct_outputs(logs, write_estimates=not no_write, write_report=report_dir is not None)
    remote = bool(dask_address)
    failed = 0
    with make_executor(jobs, dask_address) as executor:
        human = sys.stderr if as_json else sys.stdout
        results = []
        report_items = []
        jobs_list = [{"path": Path(os.path.abspath(p)) if remote else p, "config": config, "init": init,
                      "covariance": covariance, "out_dir": Path(os.path.abspath(out_dir)) if remote else out_dir,
                      "no_write": no_write, "stream": stream, "keep": report_dir is not None}
                     for p in logs]
        for done in executor.map(_run_log_job, jobs_list):
            for warning in done["warnings"]:
                _echo_err(f"arenaloc: warning: {done['path']}: {warning}")
            if done["error"] is not None:
                # One bad log does not lose the others' results: report it, go on, fail at the end.
                _echo_err(f"arenaloc: error: {done['error']}")
                failed = max(failed, 2)
                continue
            if done["internal"] is not None:
                _echo_err(f"arenaloc: internal error: {done['path']}: {done['internal']} "
                          "(set ARENALOC_DEBUG=1 for a traceback)")
                failed = 70
                continue
            if not results:
                human.write(METRICS_HEADER + "\n")
            results.append(done["result"])
            human.write(_metrics_row(done["result"]) + "\n")
            human.flush()
            if done["item"] is not None:
                report_items.append(done["item"])
    if report_dir is not None:
        try:
            index = _write_report(report_items, report_dir, config)
            human.write(f"report: {index}\n")
        except ArenalocError as exc:  # the results are not lost with the report
            _echo_err(f"arenaloc: error: {exc}")
            failed = max(failed, 2)
    if as_json:
        click.echo(dumps(results))
    if failed:
        sys.exit(failed)


def _run_log_job(job: dict) -> dict:
    """One log of `arenaloc run`: read, estimate, write, measure (in this process or on a worker).

    Returns the log's warnings (the caller prints them, in log order), its metrics row, the
    ``(log, estimate)`` pair when a report needs it, and the error that stopped it, if any (an
    ``ArenalocError``, or an unexpected exception's text: a bug on one log must not lose the
    others' results).
    """
    import time
    from dataclasses import asdict

    from .estimator.batch import localize
    from .evaluation.metrics import accuracy
    from .io import load_log
    from .io.estimates import write_estimate_csv, write_estimate_mat, write_tum
    from .validation import check_log

    start = time.perf_counter()
    path, config, init, covariance = job["path"], job["config"], job["init"], job["covariance"]
    out_dir, no_write = job["out_dir"], job["no_write"]
    done = {"path": str(path), "warnings": [], "result": None, "item": None, "error": None, "internal": None}
    try:
        log = load_log(path)
        done["warnings"] = check_log(log, config.tof.valid_status)
        if job["stream"]:
            done["result"] = _run_streaming(log, config, init, covariance, out_dir, no_write, start)
            done["warnings"] += _health_warnings(done["result"])
            return done
        est = localize(log, config, init, covariance=covariance)
        if not no_write:
            stem = out_dir / f"{log.name}_estimated"
            write_estimate_mat(est, stem.with_suffix(".mat"))
            write_estimate_csv(est, stem.with_suffix(".csv"))
            write_tum(est, stem.with_suffix(".tum"))
        result = {"log": log.name, "samples": log.n_samples, "duration_s": log.duration_s,
                  "runtime_s": est.runtime_s, "init": est.init,
                  "frame_yaw_offset_deg": float(np.degrees(est.frame_yaw_offset_rad))}
        result["divergence"] = [asdict(e) for e in est.divergence_episodes()]
        result["covariance_repairs"] = est.covariance_repairs
        done["warnings"] += _health_warnings(result)
        if log.ground_truth is not None:
            result.update(accuracy(est.X, log.ground_truth).to_dict())
        result["wall_time_s"] = time.perf_counter() - start
        done["result"] = result
        if job["keep"]:
            done["item"] = (log, est)
    except ArenalocError as exc:
        done["error"] = exc
    except Exception as exc:  # noqa: BLE001 - see the docstring
        if os.environ.get("ARENALOC_DEBUG"):
            raise
        done["internal"] = f"{type(exc).__name__}: {exc}"
    return done


def _health_warnings(result: dict) -> list[str]:
    """One warning line per divergence episode of a `run` result, and one for covariance repairs."""
    out = [f"filter diverging from {e['start_s']:.1f} s to {e['end_s']:.1f} s (median ToF NIS "
           f"{e['median_tof_nis']:.1f}; {e['ended_by']})" for e in result["divergence"]]
    if result["covariance_repairs"]:
        out.append(f"covariance repaired {result['covariance_repairs']} times (numerical trouble: the "
                   "reported uncertainty is not to be trusted there)")
    return out


def _run_streaming(log, config, init: str, covariance: str, out_dir: Path, no_write: bool,  # noqa: ANN001
                   start: float) -> dict:
    """`run --stream`: estimates written chunk by chunk; only x, y, yaw kept for the metrics."""
    import contextlib
    import time

    from dataclasses import asdict

    from .estimator.batch import best_start, diagnostics_dict, stream_estimates
    from .estimator.health import covariance_repairs, divergence_episodes
    from .estimator.state import X as IX, Y as IY, YAW as IYAW
    from .evaluation.metrics import accuracy
    from .io.atomic import atomic_output, output_folder
    from .io.estimates import estimate_csv_header, estimate_csv_rows, tum_rows

    pose, blind, offset = best_start(log, config, init)
    pose_rows = np.empty((log.n_samples, 8))
    csv_fh = tum_fh = None
    with contextlib.ExitStack() as files:
        if not no_write:
            # Each file is complete or absent: renamed into place only after its last chunk.
            stem = output_folder(out_dir) / f"{log.name}_estimated"
            csv_fh = files.enter_context(files.enter_context(atomic_output(stem.with_suffix(".csv"))).open("w"))
            tum_fh = files.enter_context(files.enter_context(atomic_output(stem.with_suffix(".tum"))).open("w"))
            csv_fh.write(estimate_csv_header(covariance != "none") + "\n")
        t0 = time.perf_counter()
        row = 0
        final_offset = offset
        kept: list = []
        for t, X, P, frame in stream_estimates(log, config, np.array(pose), blind, offset, covariance,
                                               keep_diagnostics=kept):
            final_offset = float(frame[-1])
            pose_rows[row:row + t.size, [IX, IY, IYAW]] = X[:, [IX, IY, IYAW]]
            row += t.size
            if csv_fh is not None:
                np.savetxt(csv_fh, estimate_csv_rows(t, X, P if covariance != "none" else None), delimiter=",",
                           fmt="%.9g")
                np.savetxt(tum_fh, tum_rows(t, X), fmt="%.9f", delimiter=" ")
    result = {"log": log.name, "samples": log.n_samples, "duration_s": log.duration_s,
              "runtime_s": time.perf_counter() - t0, "init": init if init in ("gt", "blind") else "pose",
              "frame_yaw_offset_deg": float(np.degrees(final_offset))}
    diag = diagnostics_dict(np.concatenate(kept) if kept else np.zeros((0, 7)))
    clock = log.physical_time(log.t_s) if config.timing.use_sample_clock else log.t_s
    result["divergence"] = [asdict(e) for e in divergence_episodes(diag, np.interp(diag["t_s"], clock, log.t_s),
                                                                    float(log.t_s[-1]))]
    result["covariance_repairs"] = covariance_repairs(diag)
    if log.ground_truth is not None:
        result.update(accuracy(pose_rows, log.ground_truth).to_dict())
    result["wall_time_s"] = time.perf_counter() - start
    return result


def _write_report(items: list, report_dir: Path, config) -> Path:  # noqa: ANN001 - EstimatorConfig
    from .arena import Arena
    from .evaluation.metrics import evaluate
    from .evaluation.report import write_report

    full = []
    for log, est in items:
        ev = None
        if log.ground_truth is not None:
            ev = evaluate(est.X, est.P, log.ground_truth, log.t_s, est.diagnostics)
        full.append((log, est, ev))
    return write_report(full, report_dir, Arena.from_config(config.arena).walls, len(config.tof.sensors))


@cli.command()
@click.argument("logs", nargs=-1, required=True, type=click.Path(path_type=Path))
@click.option("--estimates", "est_dir", type=click.Path(path_type=Path), default=Path("."), show_default=True,
              help="Folder holding <log>_estimated.mat from `arenaloc run`.")
@click.option("-o", "--out", "out_dir", type=click.Path(path_type=Path), default=Path("report"), show_default=True,
              help="Folder for the HTML report.")
@click.option("--config", "config_path", type=click.Path(path_type=Path), default=None,
              help="The config the estimates were made with (arena walls, ToF sensors).")
def report(logs: tuple[Path, ...], est_dir: Path, out_dir: Path, config_path: Path | None) -> None:
    """Rebuild the HTML report of `arenaloc run --report` from saved estimates of each LOG."""
    from .io.estimates import read_estimate_mat

    config = _load_config_checked(config_path)
    items = []
    for path in logs:
        log = _load_checked(path, config.tof.valid_status)
        est = read_estimate_mat(est_dir / f"{log.name}_estimated.mat")
        if not est.diagnostics:
            raise ArenalocError(f"{est_dir / (log.name + '_estimated.mat')}: no diagnostics (the per-reading record "
                                "the report's figures come from): run `arenaloc run` on the log again")
        if est.X.shape[0] != log.n_samples:
            raise ArenalocError(f"{est_dir / (log.name + '_estimated.mat')}: {est.X.shape[0]} rows, "
                                f"but {path} has {log.n_samples}")
        items.append((log, est))
    click.echo(f"report: {_write_report(items, out_dir, config)}")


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
    walls and per-log heading offsets; stream rates and ToF lag. Writes a profile that keeps the
    base config's filter settings and replaces only sensor and geometry values.
    """
    import datetime

    from .calibration import calibrate as run_calibration
    from .io.atomic import output_file, write_text_atomic
    from .jsonutil import dumps

    base = _load_config_checked(config_path)
    output_file(out_path)
    loaded = [_load_checked(p) for p in logs]
    cal = run_calibration(loaded, base=base)
    names = " ".join(str(p) for p in logs)
    header = (f"# arenaloc robot profile, written by `arenaloc calibrate` on {datetime.date.today().isoformat()}\n"
              f"# from: {names}\n"
              "# Sensor and geometry values are calibrated; filter settings (process, gating, stillness, init,\n"
              "# timing, accel.noise_mps2, ToF gates) are the base config's. See README, 'The robot profile'.\n")
    write_text_atomic(out_path, header + cal.to_toml(base))
    human = sys.stderr if as_json else sys.stdout
    human.write(f"profile: {out_path}\n")
    failed = False
    if report_dir is not None:
        from .calibration.report import write_report

        try:
            human.write(f"report: {write_report(cal, loaded, report_dir)}\n")
        except ArenalocError as exc:  # the figures are still printed
            _echo_err(f"arenaloc: error: {exc}")
            failed = True
    if as_json:
        click.echo(dumps(cal.summary()))
    else:
        _print_calibration(cal.summary(), human)
    if failed:
        sys.exit(2)


def _print_calibration(summary: dict, out) -> None:  # noqa: ANN001 - text stream
    """The headline calibrated figures, each with its uncertainty and source (all of them: --json)."""
    def fig(e: dict | None, fmt: str = ".6g", source: bool = True) -> str:
        if not e:
            return "-"
        if not isinstance(e.get("value"), (int, float)):  # NaN in the summary: the data cannot tell
            return f"- ({e.get('method') or 'not estimated'})"
        std = e.get("std")
        text = format(e["value"], fmt) + (f" +- {std:.2g}" if isinstance(std, (int, float)) and std else "")
        return f"{text} {e.get('unit') or ''}" + (f"  [{e.get('source', '')}]" if source else "")

    g, a, m, t = (summary.get(k) or {} for k in ("gyro", "accel", "mag", "tof"))
    w = out.write
    if g:
        ax = g["axis"]
        # The score is None (NaN in the summary) when the data cannot tell, e.g. a log without turns.
        corr = f"{ax['score']:.2f}" if isinstance(ax.get("score"), (int, float)) else "n/a"
        w(f"gyro:  yaw = {'+' if ax['sign'] > 0 else '-'}column {ax['axis'] + 1} (corr {corr})\n")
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
                w(f"accel: {key.replace('_axis', '')} = {'+' if e['sign'] > 0 else '-'}column {e['axis'] + 1}\n")
        w(f"       rest bias forward {fig(a.get('bias_forward_mps2'))}\n"
          f"       rest bias left {fig(a.get('bias_left_mps2'))}\n")
    if m:
        w(f"mag:   {m.get('verdict', '-')}\n")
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
            w(f"       signal threshold: {t['signal_threshold_verdict']}\n")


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
@click.option("--tolerance", default=0.0, show_default=True, type=click.FloatRange(0.0, 1.0, max_open=True),
              help="Write the trial closest to the base config among those within this fraction of the lowest "
                   "objective (0: the lowest).")
@click.option("--robust", "robust_weight", default=0.0, show_default=True, type=click.FloatRange(min=0.0),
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
    import datetime

    try:
        import optuna  # noqa: F401
    except ImportError:
        raise ArenalocError("tune needs Optuna, Dask and tqdm: pip install 'arenaloc[tune]'") from None
    from .io.atomic import output_file, write_text_atomic
    from .jsonutil import dumps
    from .tuning.executor import make_executor
    from .tuning.space import DEFAULT_SEARCH_SPACE, load_search_space
    from .tuning.study import default_storage, leave_one_out, redact, tune as run_tune, tuned_toml

    base = _load_config_checked(config_path)
    space = load_search_space(params_path, base) if params_path is not None else DEFAULT_SEARCH_SPACE
    loaded = [_load_checked(p, base.tof.valid_status) for p in logs]
    names = [log.name for log in loaded]
    for p, log in zip(logs, loaded):
        if log.ground_truth is None:
            raise ArenalocError(f"{p}: no ground truth: tune scores configurations against it")
    if len(set(names)) != len(names):
        raise ArenalocError(f"two logs have the same name: {sorted({n for n in names if names.count(n) > 1})}")
    if cv == "leave-one-out" and len(logs) < 2:
        raise ArenalocError("--cv leave-one-out needs at least two logs")
    del loaded
    paths = [os.path.abspath(p) for p in logs]
    output_file(out_path)  # before hours of trials, not after
    storage = storage or default_storage(out_path)
    human = sys.stderr if as_json else sys.stdout
    with make_executor(jobs, dask_address) as executor:
        human.write(f"tuning {len(space)} settings on {', '.join(names)}: {trials} trials, study {study_name!r} in "
                    f"{redact(storage)}, {executor.description}\n")
        human.flush()
        result = run_tune(paths, base, trials=trials, storage=storage, study_name=study_name, space=space,
                          resume=resume, seed=seed, executor=executor, progress=not as_json, names=names,
                          tolerance=tolerance, robust_weight=robust_weight)
        _print_tune(result, human)
        folds = None
        if cv == "leave-one-out":
            folds = leave_one_out(paths, base, trials=trials, storage=storage, study_name=study_name, space=space,
                                  resume=resume, seed=seed, executor=executor, progress=not as_json, names=names,
                                  tolerance=tolerance, robust_weight=robust_weight)
            _print_folds(folds, human)
    failed = False
    doc = result.to_dict()
    try:
        write_text_atomic(out_path, tuned_toml(result, datetime.date.today().isoformat()))
        human.write(f"tuned config: {out_path}\n")
        doc["output"] = str(out_path)
    except ArenalocError as exc:  # the trials are in the storage; the result is still printed
        _echo_err(f"arenaloc: error: {exc}")
        doc["output"], failed = None, True
    doc["cv"] = None if folds is None else {"method": "leave-one-out", "trials_per_fold": trials,
                                            "folds": [f.to_dict() for f in folds]}
    if report_dir is not None:
        from .tuning.report import write_report

        try:
            index = write_report(result, report_dir, folds)
            human.write(f"report: {index}\n")
            doc["report"] = str(index)
        except ArenalocError as exc:
            _echo_err(f"arenaloc: error: {exc}")
            doc["report"], failed = None, True
    if as_json:
        click.echo(dumps(doc))
    if failed:
        sys.exit(2)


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


def _default_data_dir() -> Path:
    return Path(os.environ.get("ARENALOC_DATA", "../shared/data"))


@cli.command()
@click.option("--data", "data_dir", type=click.Path(path_type=Path), default=None,
              help="Folder of real logs (*.mat) to time as well [default: $ARENALOC_DATA or ../shared/data].")
@click.option("--repeats", default=5, show_default=True, type=click.IntRange(min=1), help="Timed repeats of the compiled runner per log (median).")
@click.option("--json", "as_json", is_flag=True, help="Print one JSON object to stdout (text goes to stderr).")
@click.option("--faults", is_flag=True, help="Instead: position RMSE of each real task log clean and with faults injected.")
@click.option("--long-hours", default=1.0, show_default=True,
              help="Also simulate a log this long and measure the peak memory of a full-covariance run (0: skip).")
@click.option("--draws", default=5, show_default=True, type=click.IntRange(min=1),
              help="With --faults: random draws of each random fault (figures are medians over them).")
def bench(data_dir: Path | None, repeats: int, as_json: bool, faults: bool, long_hours: float, draws: int) -> None:
    """Throughput and latency of the compiled filter vs the reference and a FilterPy baseline.

    Times, in this one process: the compiled batch runner (median of --repeats), the streaming
    API called per reading from Python (median and 99th percentile latency), the dense reference
    filter, and the same filter written with FilterPy (needs `pip install arenaloc[bench]`).

    With --faults: each real task log is run clean and with each fault injected (50% of ToF
    readings dropped; all ToF silent for 3 s mid-run; 5% of ToF readings replaced by uniform
    0.05-4 m; gyro bias step +0.02 rad/s halfway; accelerometer spikes; timestamp jitter +-2 ms),
    reporting RMSE clean vs faulted and the time to get back within 5 cm after the blackout.
    Random faults are drawn --draws times: median ratio, and the worst draw.
    """
    from dataclasses import asdict

    from . import bench as b
    from .config import default_config
    from .io import load_log
    from .jsonutil import dumps

    config = default_config()
    data_dir = data_dir if data_dir is not None else _default_data_dir()
    if faults:
        if not data_dir.is_dir():
            raise ArenalocError(f"{data_dir}: no such folder of real task logs (--faults needs them)")
        paths = sorted(data_dir.glob("task*.mat"))
        if not paths:
            raise ArenalocError(f"{data_dir}: no task*.mat logs in this folder (--faults needs them)")
        _bench_faults([load_log(p) for p in paths], config, as_json, draws)
        return
    logs = []
    notes = []
    if data_dir.is_dir():
        logs += [load_log(p) for p in sorted(data_dir.glob("task*.mat"))]
    else:
        notes.append(f"no real logs at {data_dir}: timing simulated data only")
    logs += _bench_simulated_logs()
    if not logs:
        raise ArenalocError("nothing to benchmark: no real logs and no simulator")
    filterpy = b.has_filterpy()
    if not filterpy:
        notes.append("FilterPy not installed (pip install 'arenaloc[bench]'): no baseline")
    human = sys.stderr if as_json else sys.stdout
    human.write(f"{'log':<16} {'rows':>7} {'compiled/s':>11} {'x_realtime':>10} {'stream/s':>9} {'lat_med_us':>10}"
                f" {'lat_p99_us':>10} {'reference/s':>11} {'filterpy/s':>10} {'vs_fpy':>7}\n")
    results = []
    for log in logs:
        r = b.bench_log(log, config, repeats=repeats, filterpy=filterpy)
        results.append(r)
        fp = f"{r.filterpy_samples_per_s:>10.0f} {r.compiled_samples_per_s / r.filterpy_samples_per_s:>6.0f}x" \
            if r.filterpy_samples_per_s else f"{'-':>10} {'-':>7}"
        human.write(f"{r.log:<16} {r.samples:>7} {r.compiled_samples_per_s:>11.0f} {r.compiled_samples_per_s / 200:>10.0f}"
                    f" {r.streaming_samples_per_s:>9.0f} {r.streaming_latency_median_us:>10.1f}"
                    f" {r.streaming_latency_p99_us:>10.1f} {r.reference_samples_per_s:>11.0f} {fp}\n")
        human.flush()
    total = sum(r.samples for r in results)

    def overall(attr: str) -> float | None:
        if any(getattr(r, attr) is None for r in results):
            return None
        return total / sum(r.samples / getattr(r, attr) for r in results)

    compiled, reference, fpy = overall("compiled_samples_per_s"), overall("reference_samples_per_s"), \
        overall("filterpy_samples_per_s")
    peak_mb, _ = b.peak_memory_of_run(max(logs, key=lambda lg: lg.n_samples), config)
    result = b.BenchResult(
        logs=results, compiled_samples_per_s=compiled, reference_samples_per_s=reference,
        filterpy_samples_per_s=fpy, speedup_vs_filterpy=compiled / fpy if fpy else None,
        speedup_vs_reference=compiled / reference if reference else None, realtime_factor=compiled / 200.0,
        streaming_latency_median_us=float(np.median([r.streaming_latency_median_us for r in results])),
        streaming_latency_p99_us=float(np.median([r.streaming_latency_p99_us for r in results])),
        peak_memory_mb=peak_mb, notes=notes)
    if long_hours > 0:
        from dataclasses import replace as dc_replace

        from .simulation import simulate as run_simulation

        human.write(f"simulating a {long_hours:g} h log for the memory test ...\n")
        human.flush()
        long_log = run_simulation("random", seed=0, duration_s=3600.0 * long_hours)
        long_peak, long_rate = b.peak_memory_of_run(long_log, config, covariance="full")
        result = dc_replace(result, long_log_hours=long_hours, long_log_peak_memory_mb=long_peak,
                            long_log_samples_per_s=long_rate)
        human.write(f"{long_hours:g} h log: {long_log.n_samples:,} rows, full covariance: peak memory of the run"
                    f" {long_peak:,.0f} MB (estimate {long_log.n_samples * 72 * 8 / 1e6:,.0f} MB of it),"
                    f" {long_rate:,.0f} rows/s\n")
    human.write(f"overall: compiled {compiled:,.0f} rows/s ({compiled / 200:,.0f}x real time)"
                + (f", {result.speedup_vs_filterpy:.0f}x FilterPy" if fpy else "")
                + (f", {result.speedup_vs_reference:.0f}x reference" if reference else "")
                + f"; streaming latency median {result.streaming_latency_median_us:.1f} us,"
                  f" p99 {result.streaming_latency_p99_us:.1f} us; peak memory {peak_mb:.1f} MB\n")
    for note in notes:
        human.write(f"note: {note}\n")
    if as_json:
        click.echo(dumps(asdict(result)))


def _bench_faults(logs: list, config, as_json: bool, draws: int) -> None:  # noqa: ANN001 - SensorLog, EstimatorConfig
    from dataclasses import asdict

    from . import bench as b
    from .jsonutil import dumps

    human = sys.stderr if as_json else sys.stdout
    human.write(f"random faults: median over {draws} draws (worst draw in brackets)\n")
    human.write(f"{'log':<10} {'fault':<22} {'clean_m':>8} {'faulted_m':>9} {'ratio':>6} {'finite':>6}"
                f" {'blackout_max_m':>14} {'back_in_5cm_s':>13}\n")
    rows = []
    for log in logs:
        for r in b.fault_bench(log, config, draws=draws):
            rows.append(r)
            extra = (f" {r.max_error_during_blackout_m:>14.3f} {r.recovery_s:>13.2f}"
                     if r.recovery_s is not None else (f"  (worst {max(r.draw_ratios):.2f})" if r.draw_ratios else ""))
            human.write(f"{r.log:<10} {r.fault:<22} {r.clean_position_rmse_m:>8.4f} {r.position_rmse_m:>9.4f}"
                        f" {r.ratio:>6.2f} {str(r.finite):>6}{extra}\n")
        human.flush()
    if as_json:
        click.echo(dumps([asdict(r) for r in rows]))


def _bench_simulated_logs() -> list:
    """The simulated circuit (seed 0): always there, whatever data the machine has."""
    from .simulation import simulate

    return [simulate("circuit", seed=0)]


@cli.command()
@click.argument("scenario")
@click.option("-o", "--out", "out_path", type=click.Path(path_type=Path), default=None,
              help="Output file, .csv or .mat (plain struct of Simulink signals) [default: sim_<scenario>_s<seed>.csv].")
@click.option("--seed", default=0, show_default=True, help="Random seed (the same seed gives the same log).")
@click.option("--duration", "duration_s", type=float, default=None, help="Length in seconds (default: the scenario's own).")
@click.option("--holes", is_flag=True, help="Put holes in the walls, through which a beam sees an outer wall.")
def simulate(scenario: str, out_path: Path | None, seed: int, duration_s: float | None, holes: bool) -> None:
    """Simulate a run of SCENARIO (circuit, straight, spin, random, still) and write it as a log."""
    from .io.atomic import write_atomic
    from .io.csv import write_csv_log
    from .io.simulink import write_plain_mat
    from .simulation import simulate as run_simulation

    options = {"wall_holes": True} if holes else {}
    log = run_simulation(scenario, seed=seed, duration_s=duration_s, **options)
    path = out_path if out_path is not None else Path(f"{log.name}.csv")
    if path.suffix.lower() == ".mat":
        write_plain_mat(log, path)
    elif path.suffix.lower() == ".csv":
        write_atomic(path, lambda tmp: write_csv_log(log, tmp))
    else:
        raise ArenalocError(f"{path}: unknown output format {path.suffix or '(no suffix)'}; use .csv or .mat")
    click.echo(f"{path}: {log.n_samples} rows, {log.duration_s:.1f} s of {scenario} (seed {seed})")


@cli.command()
@click.option("--out", "out_dir", type=click.Path(path_type=Path), default=Path("demo_out"), show_default=True,
              help="Folder for the simulated log, the estimates and the report.")
@click.option("--seed", default=0, show_default=True, help="Seed of the simulated circuit.")
def demo(out_dir: Path, seed: int) -> None:
    """Simulate a circuit, estimate it, evaluate against the exact truth, write the report."""
    from .config import default_config
    from .estimator.batch import localize
    from .evaluation.metrics import evaluate
    from .io.atomic import output_folder, write_atomic
    from .io.csv import write_csv_log
    from .io.estimates import write_estimate_csv, write_estimate_mat, write_tum
    from .simulation import simulate as run_simulation

    output_folder(out_dir)
    config = default_config()
    click.echo("simulating a task2-like circuit (IMU 104 Hz with dropped packets, 3 ToF at 10 Hz, mocap truth) ...")
    log = run_simulation("circuit", seed=seed)
    log_path = write_atomic(out_dir / f"{log.name}.csv", lambda tmp: write_csv_log(log, tmp))
    click.echo("estimating (the first run compiles the filter; later runs load it from the cache) ...")
    est = localize(log, config, "gt")
    stem = out_dir / f"{log.name}_estimated"
    write_estimate_mat(est, stem.with_suffix(".mat"))
    write_estimate_csv(est, stem.with_suffix(".csv"))
    write_tum(est, stem.with_suffix(".tum"))
    ev = evaluate(est.X, est.P, log.ground_truth, log.t_s, est.diagnostics)
    index = _write_report([(log, est)], out_dir / "report", config)
    a = ev.accuracy
    click.echo(f"\n{log.name}: {log.n_samples} rows, {log.duration_s:.1f} s; filter time {est.runtime_s * 1e3:.1f} ms")
    click.echo(f"  position RMSE {a.position_rmse_m:.4f} m, yaw RMSE {a.yaw_rmse_deg:.2f} deg, "
               f"max error {a.max_position_error_m:.3f} m, final error {a.final_position_error_m:.3f} m")
    click.echo(f"  NEES mean {ev.nees_mean:.2f} (3 if consistent); RPE over 1 s {ev.rpe_translation_rmse_m:.4f} m")
    click.echo(f"\nlog:       {log_path}\nestimates: {stem}.mat / .csv / .tum\nreport:    {index}")
    click.echo(f"next: arenaloc run {log_path} --report {out_dir / 'report_again'}")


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
