"""One ``arenaloc live`` session: open the source, sinks and recording, run until the end or a signal."""

from __future__ import annotations

import sys
import threading
from pathlib import Path
from typing import IO

from ..config import EstimatorConfig
from ..errors import ArenalocError
from .loop import FoxgloveSink, JsonLinesSink, LiveOptions, LiveSummary, Sink, UdpSink, run_live, stop_on_signals, warm_up
from .recording import Recorder
from .sources import open_source, parse_address


def open_sink(spec: str) -> Sink:
    """``-`` (JSON lines on stdout) or ``udp://HOST:PORT`` (one JSON object per datagram)."""
    if spec == "-":
        return JsonLinesSink(sys.stdout)
    a = parse_address(spec, ("udp",))
    return UdpSink(a.host, a.port)


def live_session(source: str, config: EstimatorConfig, options: LiveOptions, out: str = "-",
                 record_dir: Path | None = None, init: str = "gt", status: IO[str] | None = None,
                 stop: threading.Event | None = None, foxglove: tuple[str, int] | None = None) -> LiveSummary:
    """Run ``arenaloc live``: ``source`` and ``out`` as :func:`~arenaloc.live.sources.open_source`
    and :func:`open_sink` take them, recording into ``record_dir`` when given, and serving the
    poses to Foxglove on ``foxglove`` (host, port) when given; SIGINT and SIGTERM end it cleanly
    (the recording is finished). The summary is also the output's last record.

    ``init`` chooses a ``replay:`` source's start pose as ``arenaloc run --init`` does.
    """
    if record_dir is not None and record_dir.exists() and not record_dir.is_dir():
        raise ArenalocError(f"{record_dir}: --record must be a folder")
    sink = open_sink(out)
    sinks: list[Sink] = [sink]
    fox = FoxgloveSink(*foxglove) if foxglove is not None else None
    if fox is not None:
        sinks.append(fox)
    try:
        warm_up(config)
        src = open_source(source, config, init)
        recorder = Recorder(record_dir) if record_dir is not None else None
        if status is not None:  # tells a person, or a test, that the source is open
            status.write(f"live: reading {src.name}" + (f"; Foxglove on ws://{foxglove[0]}:{fox.server.port}" if fox else "")
                         + "\n")
            status.flush()
        with stop_on_signals(stop if stop is not None else threading.Event()) as event:
            summary = run_live(src, config, options, sinks, recorder, event, status)
    finally:
        if fox is not None:
            fox.close()
    sink.write(summary.to_dict())
    sink.flush()
    return summary
