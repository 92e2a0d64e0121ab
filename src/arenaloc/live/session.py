"""One ``arenaloc live`` session: open the source first, get the filter ready, run until the end or a signal."""

from __future__ import annotations

import sys
import threading
import time
from pathlib import Path
from typing import IO, TYPE_CHECKING

from ..config import EstimatorConfig
from .sources import ReadAhead, Source, parse_address, start_reading

if TYPE_CHECKING:
    from .loop import LiveOptions, LiveSummary, Sink


def open_sink(spec: str) -> Sink:
    """``-`` (JSON lines on stdout) or ``udp://HOST:PORT`` (one JSON object per datagram)."""
    from .loop import JsonLinesSink, UdpSink

    if spec == "-":
        return JsonLinesSink(sys.stdout)
    a = parse_address(spec, ("udp",), option="--out")
    return UdpSink(a.host, a.port)


def check_outputs(out: str, record_dir: Path | None = None) -> None:
    """Refuse an ``out`` that :func:`open_sink` would not take, and make the recording folder
    ``record_dir`` (an :class:`~arenaloc.errors.OutputError` if it is a file or cannot be made):
    cheap checks, no filter imported, so that ``arenaloc live`` makes them before it opens its source."""
    from ..io import atomic
    from .recording import recording_files

    if out != "-":
        parse_address(out, ("udp",), option="--out")
    if record_dir is not None:
        atomic.check_outputs(recording_files(atomic.output_folder(record_dir, "--record folder")))


def live_session(source: str | Source, config: EstimatorConfig, options: LiveOptions, out: str = "-",
                 record_dir: Path | None = None, init: str = "gt", status: IO[str] | None = None,
                 stop: threading.Event | None = None, foxglove: tuple[str, int] | None = None) -> LiveSummary:
    """Run ``arenaloc live``: ``source`` as :func:`~arenaloc.live.sources.open_source` takes it (or
    a source already reading, :func:`~arenaloc.live.sources.start_reading`'s), ``out`` as
    :func:`open_sink` takes it, recording into ``record_dir`` when given, and serving the poses to
    Foxglove on ``foxglove`` (host, port) when given; SIGINT and SIGTERM end it cleanly (the
    recording is finished). The summary is also the output's last record.

    The source is read from the moment it is open; what arrives while the filter compiles (or
    loads from numba's cache) is kept and applied once it is ready, as ``status`` is told.
    ``init`` chooses a ``replay:`` source's start pose as ``arenaloc run --init`` does.
    """
    check_outputs(out, record_dir)
    src = start_reading(source, config, init, status) if isinstance(source, str) else source
    fox = None
    try:
        from ..compiling import compile_notice
        from .loop import FoxgloveSink, run_live, stop_on_signals, warm_up
        from .recording import Recorder

        sink = open_sink(out)
        sinks: list[Sink] = [sink]
        # The recording folder is opened before the filter is compiled: a read-only or full file
        # system is said at once, not after a minute.
        recorder = Recorder(record_dir) if record_dir is not None else None
        try:
            fox = FoxgloveSink(*foxglove, config) if foxglove is not None else None
            if fox is not None:
                sinks.append(fox)
            said = _Said(status)
            began = time.perf_counter()
            with compile_notice(said, "live: compiling the filter (first run on this machine; later runs load it "
                                      "from the cache) ..."):
                warm_up(config, options.start)
        except BaseException:
            if recorder is not None:
                recorder.close()  # nothing recorded yet: the journals go
            raise
        kept = src.ready() if isinstance(src, ReadAhead) else 0
        if status is not None:  # tells a person, or a test, that readings are applied from now on
            how = "compiled" if said.lines else "loaded"
            status.write(f"live: ready: filter {how} in {time.perf_counter() - began:.1f} s; {kept} lines kept "
                         "meanwhile, applied now" + (f"; Foxglove on ws://{foxglove[0]}:{fox.server.port}" if fox else "")
                         + ("" if options.start is not None else "; the filter starts at the robot's `pose` line")
                         + "\n")
            status.flush()
        with stop_on_signals(stop if stop is not None else threading.Event()) as event:
            summary = run_live(src, config, options, sinks, recorder, event, status)
    except BaseException:
        src.close()
        raise
    finally:
        if fox is not None:
            fox.close()
    sink.write(summary.to_dict())
    sink.flush()
    return summary


class _Said:
    """A ``notify`` that writes each line to a status stream and counts them."""

    def __init__(self, status: IO[str] | None) -> None:
        self.status, self.lines = status, 0

    def __call__(self, line: str) -> None:
        self.lines += 1
        if self.status is not None:
            self.status.write(line + "\n")
            self.status.flush()
