"""How the live loop runs (:class:`LiveOptions`), apart from the loop so that the command line
checks its options before it opens the source or imports the filter."""

from __future__ import annotations

import math
from dataclasses import dataclass

from ..errors import ArenalocError

__all__ = ["LiveOptions"]


@dataclass(frozen=True)
class LiveOptions:
    """How the live loop runs.

    Attributes
    ----------
    history_s : float
        How late a reading may arrive and still be applied at its own time [s].
    rate_hz : float or None
        Emit the pose at this fixed rate (predicted to the current time) instead of after
        every reading.
    silent_after_s : float
        A sensor that sent before and has been quiet this long is reported silent [s].
    status_every_s : float
        Seconds between status lines on stderr (0: none).
    poll_s : float
        Longest wait for a line before the loop does its periodic checks [s].
    start : tuple of 4 floats or None
        Start pose ``(x_m, y_m, yaw_rad, frame_yaw_offset_rad)``; None waits for the stream's
        ``pose`` message.
    lag_s : float
        Emit, after each reading, the pose this many seconds behind the newest reading (the state
        after the last reading at or before that time) instead of the newest pose: late readings
        up to ``lag_s`` are then already in every emitted pose; 0 emits the newest. At most
        ``history_s``; not with ``rate_hz``.
    max_jump_s : float
        A reading further than this ahead of the newest one is not applied (``time jump``): one
        corrupted timestamp would otherwise move the filter's clock so far that every later
        reading is too late [s].
    """

    history_s: float = 0.5
    rate_hz: float | None = None
    silent_after_s: float = 0.5
    status_every_s: float = 5.0
    poll_s: float = 0.05
    start: tuple[float, float, float, float] | None = None
    max_jump_s: float = 1.0
    lag_s: float = 0.0

    def __post_init__(self) -> None:
        for name in ("history_s", "silent_after_s", "status_every_s", "poll_s", "max_jump_s", "lag_s"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0):
                raise ArenalocError(f"--{name[:-2].replace('_', '-')} {value!r}: must be a finite number >= 0")
        if self.rate_hz is not None and not (math.isfinite(self.rate_hz) and self.rate_hz > 0):
            raise ArenalocError(f"--rate {self.rate_hz!r}: must be a finite number > 0 (Hz)")
        if self.start is not None and not all(math.isfinite(v) for v in self.start):
            raise ArenalocError(f"--init {self.start}: the start pose must be finite numbers")
        if not 0.0 <= self.lag_s <= self.history_s:
            raise ArenalocError(f"--lag {self.lag_s:g}: must be between 0 and --history ({self.history_s:g} s)")
        if self.lag_s > 0 and self.rate_hz is not None:
            raise ArenalocError("--lag and --rate cannot be combined: a lagged pose is emitted per reading")
