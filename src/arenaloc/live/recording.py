"""The recording of a live run: what arrived, as a CSV log ``arenaloc run`` reads, and the estimates.

While the run goes, two journals in the folder grow and are flushed after every batch of lines:
``recording.partial.csv`` (one row per message in arrival order, in the CSV log format of
:mod:`arenaloc.io.csv`) and ``estimates.partial.csv`` (the estimate CSV columns of
:mod:`arenaloc.io.estimates`, one row per applied reading: the filter's state just after it, at
its time). When a late reading rewinds the filter, the rows from its time on are replaced by the
states re-computed with it (:meth:`Recorder.drop_estimates_from`, then new rows), so the file
always holds the trajectory as the filter now knows it, not the poses as first emitted. At the end (also on Ctrl-C or SIGTERM)
the final files are written to a temporary file in the same folder and moved into place with
``os.replace`` (:func:`arenaloc.io.atomic.write_atomic`), so they are either whole or absent, and the journals are removed:

* ``recording.csv``: every reading and ground-truth row that arrived, sorted by time, on a
  timebase of the distinct message times (a reading arriving twice for the same stream and
  time is kept once). Time is the robot's clock, the clock the filter ran on.
* ``estimates.csv``: the trajectory corrected by every rewind: one row per applied reading, in
  filter order (rows at one time: the last is the state after every reading at that time, the
  row ``arenaloc run`` gives). With every reading within the history it equals the in-order
  run's rows.

If the process dies without a chance to finish (SIGKILL, power loss), the journals hold
everything up to the last flush; ``recording.partial.csv`` reads as a log once sorted by time.

Each of the four files replaces only an earlier recording's (:mod:`arenaloc.io.own`): someone's
file of one of these names in the folder is refused before anything is recorded.
"""

from __future__ import annotations

from bisect import bisect_left
from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..errors import OutputError
from ..io.atomic import check_outputs, output_folder, write_atomic
from ..io.csv import GT_COLUMNS, write_csv_log
from ..io.estimates import ESTIMATE_CSV, estimate_csv_header, save_rows
from ..io.own import LIVE_RECORDING, OutputKind, first_line_starts
from ..log import STREAM_COLUMNS, GroundTruth, SensorLog, Stream
from .protocol import POSE, TRUTH, Message, format_message

#: Columns of the journal and of the final recording, in the CSV log's naming.
_KINDS = tuple(STREAM_COLUMNS) + (TRUTH,)
#: How the messages' journal begins.
_JOURNAL_MARK = "# arenaloc live recording"
#: The messages' journal (``recording.partial.csv``) of an earlier recording, finished or killed.
LIVE_JOURNAL = OutputKind("live recording journal", first_line_starts(_JOURNAL_MARK))


@dataclass(frozen=True)
class RecordingFiles:
    """Where a finished recording is.

    Attributes
    ----------
    log_path : Path
        The CSV log of what arrived (None if nothing did).
    estimates_path : Path
        The estimate CSV (None if no estimate was emitted).
    messages : int
        Readings and ground-truth rows recorded.
    """

    log_path: Path | None
    estimates_path: Path | None
    messages: int


def recording_files(folder: Path, name: str = "recording") -> list[tuple[Path, OutputKind]]:
    """The files a recording called ``name`` writes into ``folder`` (journals, then final files),
    each with its kind: what ``live --record`` checks before it opens its source."""
    return [(folder / f"{name}.partial.csv", LIVE_JOURNAL), (folder / "estimates.partial.csv", ESTIMATE_CSV),
            (folder / f"{name}.csv", LIVE_RECORDING), (folder / "estimates.csv", ESTIMATE_CSV)]


class Recorder:
    """Records messages and estimates into ``folder`` (see the module docstring)."""

    def __init__(self, folder: str | Path, name: str = "recording") -> None:
        """Create ``folder`` if needed and open the journals there: an :class:`OutputError` (a
        read-only or full file system, no permission) before anything is recorded."""
        self.folder = output_folder(folder, "--record folder")
        self.name = name
        # Every file this recording writes, checked before any is opened (a journal is opened "w").
        check_outputs(self.files())
        self._messages: list[Message] = []
        self._estimates: list[list[float]] = []
        self._estimate_t: list[float] = []  # row times, non-decreasing: where a rewind cuts
        self._estimate_at: list[int] = []  # byte offset of each row in the journal
        header = ["time_s"]
        self._offset: dict[str, int] = {}
        for kind in _KINDS:
            cols = [c for c in GT_COLUMNS] if kind == TRUTH else [f"{kind}.{c}" for c in STREAM_COLUMNS[kind]]
            self._offset[kind] = len(header)
            header += cols
        self._width = len(header)
        self._journal = self._est_journal = None
        self._closed = False
        try:
            self._journal = (self.folder / f"{name}.partial.csv").open("w", newline="")
            self._journal.write(f"{_JOURNAL_MARK} {name} (arrival order; see arenaloc.live.recording)\n")
            self._journal.write(",".join(header) + "\n")
            # Binary, so that a rewind can truncate it at a row's byte offset.
            self._est_journal = (self.folder / "estimates.partial.csv").open("wb")
            self._est_journal.write((estimate_csv_header(True) + "\n").encode())
            self._est_end = self._est_journal.tell()
            self.flush()
        except (OSError, OutputError) as exc:
            self._closed = True
            for fh in (self._journal, self._est_journal):
                if fh is not None:
                    try:
                        fh.close()
                    except OSError:
                        pass
            for journal in (self.folder / f"{name}.partial.csv", self.folder / "estimates.partial.csv"):
                try:
                    journal.unlink(missing_ok=True)
                except OSError:
                    pass
            if isinstance(exc, OutputError):
                raise
            raise self._error(exc) from None

    def files(self) -> list[tuple[Path, OutputKind]]:
        """The files the recording writes into its folder (journals, then final files), each with its kind."""
        return recording_files(self.folder, self.name)

    def _error(self, exc: OSError) -> OutputError:
        """The recording's folder named with what went wrong writing it."""
        return OutputError(self.folder, f"cannot write the recording: {exc.strerror or type(exc).__name__}")

    @contextmanager
    def _writing(self) -> Iterator[None]:
        """An ``OSError`` within (a full disk) as an :class:`OutputError` naming the folder."""
        try:
            yield
        except OSError as exc:
            raise self._error(exc) from None

    def add(self, message: Message) -> None:
        """Record one received message (the start pose as a comment line)."""
        if message.kind == POSE:
            with self._writing():
                self._journal.write("# " + format_message(message))
            return
        self._messages.append(message)
        cells = [""] * self._width
        cells[0] = repr(message.t_s)
        o = self._offset[message.kind]
        cells[o:o + len(message.values)] = [repr(v) for v in message.values]
        with self._writing():
            self._journal.write(",".join(cells) + "\n")

    def add_estimate(self, t_s: float, state: Sequence[float], variance: np.ndarray) -> None:
        """Record the filter's estimate at ``t_s`` (not before the last row's time): the 8 states and their variances."""
        row = [t_s, *state, *np.sqrt(np.maximum(variance, 0.0)).tolist()]
        self._estimates.append(row)
        self._estimate_t.append(t_s)
        self._estimate_at.append(self._est_end)
        line = (",".join(map(repr, row)) + "\n").encode()
        with self._writing():
            self._est_journal.write(line)
        self._est_end += len(line)

    def drop_estimates_from(self, t_s: float) -> None:
        """Forget the estimate rows at ``t_s`` and later (a late reading at ``t_s`` changed them);
        the journal is cut there too."""
        k = bisect_left(self._estimate_t, t_s)
        if k == len(self._estimates):
            return
        self._est_end = self._estimate_at[k]
        del self._estimates[k:], self._estimate_t[k:], self._estimate_at[k:]
        with self._writing():
            self._est_journal.seek(self._est_end)
            self._est_journal.truncate()

    def flush(self) -> None:
        """Push the journals to the operating system (called after every batch of lines)."""
        with self._writing():
            self._journal.flush()
            self._est_journal.flush()

    def close(self) -> RecordingFiles:
        """Write the final files atomically and remove the journals."""
        if self._closed:
            raise RuntimeError("recording already closed")
        self._closed = True
        try:
            self._journal.close()
        except OSError:
            pass  # what it could not hold is in self._messages: the final file is written from those
        try:
            self._est_journal.close()
        except OSError:
            pass
        log_path = est_path = None
        if self._messages:
            log_path = write_atomic(self.folder / f"{self.name}.csv", lambda p: write_csv_log(self.as_log(), p),
                                    LIVE_RECORDING)
        if self._estimates:
            rows = np.array(self._estimates, dtype=float)
            est_path = write_atomic(self.folder / "estimates.csv", lambda p: _write_rows(p, rows), ESTIMATE_CSV)
        for journal in (self.folder / f"{self.name}.partial.csv", self.folder / "estimates.partial.csv"):
            journal.unlink(missing_ok=True)
        return RecordingFiles(log_path, est_path, len(self._messages))

    def as_log(self) -> SensorLog:
        """What arrived so far as a :class:`SensorLog` (see ``recording.csv`` in the module docstring)."""
        t_all = np.array([m.t_s for m in self._messages], dtype=float)
        timebase = np.unique(t_all)
        streams: dict[str, Stream] = {}
        truth = None
        for kind in _KINDS:
            picked = [m for m in self._messages if m.kind == kind]
            if not picked:
                continue
            rows = np.searchsorted(timebase, [m.t_s for m in picked])
            width = 7 if kind == TRUTH else len(STREAM_COLUMNS[kind])
            block = np.full((timebase.size, width), np.nan)
            block[rows] = np.array([m.values for m in picked], dtype=float)
            if kind == TRUTH:
                truth = GroundTruth(timebase, block[:, :3], block[:, 3:])
            else:
                mask = np.zeros(timebase.size, dtype=bool)
                mask[rows] = True
                streams[kind] = Stream(kind, timebase, block, mask)
        return SensorLog(self.name, timebase, streams, ground_truth=truth, meta={"format": "arenaloc live recording"})


def _write_rows(path: Path, rows: np.ndarray) -> None:
    """The recording's estimates with the estimate CSV's header, by the one block row writer."""
    with open(path, "w") as fh:
        save_rows(fh, rows, "%.9g", ",", header=estimate_csv_header(True))
