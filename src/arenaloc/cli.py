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


def _fmt_list(values: list[float]) -> str:
    return "[" + ", ".join(f"{v:.4g}" for v in values) + "]"


def _print_summary(summary, out) -> None:  # noqa: ANN001 - LogSummary, text stream
    w = out.write
    w(f"{summary.log}: {summary.samples} rows, {summary.duration_s:.2f} s, timebase dt {summary.timebase_dt_s * 1e3:.2f} ms\n")
    w(f"  {'stream':<9} {'readings':>8} {'rate_hz':>8} {'max_gap_s':>9} {'gaps':>5} {'nan':>5}  range\n")
    for s in summary.streams:
        w(f"  {s.name:<9} {s.readings:>8} {s.rate_hz:>8.2f} {s.max_interval_s:>9.3f} {s.gaps:>5} {s.nan_count:>5}"
          f"  min {_fmt_list(s.minimum)} max {_fmt_list(s.maximum)}\n")
        if s.status_histogram is not None:
            hist = ", ".join(f"{k}: {v}" for k, v in s.status_histogram.items())
            w(f"  {'':<9} range status histogram {{{hist}}}\n")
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


@click.group(context_settings={"help_option_names": ["-h", "--help"]})
@click.version_option(package_name="arenaloc")
def cli() -> None:
    """arenaloc: 2D localization of a ground robot in a walled arena (IMU + ToF EKF)."""


@cli.command()
@click.argument("logs", nargs=-1, required=True, type=click.Path(path_type=Path))
@click.option("--json", "as_json", is_flag=True, help="Print one JSON array (one object per log) to stdout.")
def inspect(logs: tuple[Path, ...], as_json: bool) -> None:
    """Show the streams of each LOG: readings, true rates, gaps, ranges, ground-truth quality."""
    from .inspection import summarize_log
    from .io import load_log
    from .jsonutil import dumps

    summaries = [summarize_log(load_log(p)) for p in logs]
    if as_json:
        click.echo(dumps([s.to_dict() for s in summaries]))
    else:
        for s in summaries:
            _print_summary(s, sys.stdout)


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
def run(logs: tuple[Path, ...], out_dir: Path, config_path: Path | None, init: str, as_json: bool,
        covariance: str, no_write: bool) -> None:
    """Estimate the trajectory of each LOG; write estimates, print accuracy where there is ground truth.

    Writes <log>_estimated.mat (X_Est N x 8, P_Est 8 x 8 x N, t), <log>_estimated.csv (states and
    their standard deviations) and <log>_estimated.tum (TUM trajectory) on the log's 200 Hz timebase.
    """
    import time

    from .config import load_config
    from .estimator.batch import localize
    from .evaluation.metrics import accuracy
    from .io import load_log
    from .io.estimates import write_estimate_csv, write_estimate_mat, write_tum
    from .jsonutil import dumps

    config = load_config(config_path)
    if init not in ("gt", "blind"):
        from .estimator.init import parse_pose

        parse_pose(init)  # fail before reading any log
    if not no_write:
        out_dir.mkdir(parents=True, exist_ok=True)
    human = sys.stderr if as_json else sys.stdout
    human.write(METRICS_HEADER + "\n")
    results = []
    for path in logs:
        start = time.perf_counter()
        log = load_log(path)
        est = localize(log, config, init, covariance=covariance)
        if not no_write:
            stem = out_dir / f"{log.name}_estimated"
            write_estimate_mat(est, stem.with_suffix(".mat"))
            write_estimate_csv(est, stem.with_suffix(".csv"))
            write_tum(est, stem.with_suffix(".tum"))
        result = {"log": log.name, "samples": log.n_samples, "duration_s": log.duration_s,
                  "runtime_s": est.runtime_s, "init": est.init,
                  "frame_yaw_offset_deg": float(np.degrees(est.frame_yaw_offset_rad))}
        if log.ground_truth is not None:
            result.update(accuracy(est.X, log.ground_truth).to_dict())
        result["wall_time_s"] = time.perf_counter() - start
        results.append(result)
        human.write(_metrics_row(result) + "\n")
        human.flush()
    if as_json:
        click.echo(dumps(results))


def main() -> None:
    """Entry point: run the CLI, turning known errors into one line on stderr."""
    try:
        cli.main(standalone_mode=False)
    except click.exceptions.Abort:
        _echo_err("arenaloc: aborted")
        sys.exit(130)
    except click.ClickException as exc:
        exc.show()
        sys.exit(exc.exit_code)
    except ArenalocError as exc:
        _echo_err(f"arenaloc: error: {exc}")
        sys.exit(2)
    except KeyboardInterrupt:
        _echo_err("arenaloc: interrupted")
        sys.exit(130)
    except Exception as exc:  # noqa: BLE001 - the contract is: no traceback for users
        if os.environ.get("ARENALOC_DEBUG"):
            raise
        _echo_err(f"arenaloc: internal error: {type(exc).__name__}: {exc} (set ARENALOC_DEBUG=1 for a traceback)")
        sys.exit(70)


if __name__ == "__main__":
    main()
