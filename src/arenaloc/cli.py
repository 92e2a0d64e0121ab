"""The `arenaloc` command line.

Heavy modules (numba, matplotlib, mat-io) are imported inside the commands that need them so
that ``arenaloc --help`` and small commands start quickly.
"""

from __future__ import annotations

import os
import sys
from pathlib import Path

import click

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
