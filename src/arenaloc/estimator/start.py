"""Where a run starts, as a typed value: from ground truth, at a given pose, or blind in a region.

The core takes a :class:`Start` instead of a string parsed inside it; the command line's
``--init gt|blind|global|X,Y,YAW`` becomes one with :meth:`Start.parse`. A start is checked against the
arena before any log is read (:meth:`Start.check`): a pose must lie inside the walls, outside
every obstacle and ``arena.margin_m`` from every wall (a point-in-polygon test on the wall
segments, :meth:`arenaloc.arena.Arena.contains`, not the walls' bounding box, which would pass a
pose in the missing corner of an L-shaped arena), the rule :func:`start_pose_problem` states for
every start pose (``arenaloc live`` applies it to a robot's ``pose`` line); a blind start's
region must lie inside the walls.
"""

from __future__ import annotations

import enum
import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING

from ..angles import wrap_rad
from ..checks import as_number
from ..config import EstimatorConfig
from ..errors import ArenalocError

if TYPE_CHECKING:
    from ..arena import Arena


class StartKind(str, enum.Enum):
    """How the start pose is found; the value is the label results carry (``init`` in ``run --json``)."""

    TRUTH = "gt"
    POSE = "pose"
    BLIND = "blind"
    GLOBAL = "global"


@dataclass(frozen=True)
class Start:
    """A run's start. Build one with :meth:`from_truth`, :meth:`pose`, :meth:`blind`, :meth:`global_` or :meth:`parse`.

    Attributes
    ----------
    kind : StartKind
        Ground truth's first valid pose, an explicit pose, or a blind search.
    pose_m_rad : tuple (x_m, y_m, yaw_rad) or None
        The explicit pose (``POSE`` only).
    region_m : tuple (x_min, x_max, y_min, y_max) or None
        The blind search's region; None: ``config.init.blind_region_m`` (``BLIND`` only).
    text : str
        How the user wrote it (``--init`` value), for error messages.
    """

    kind: StartKind
    pose_m_rad: tuple[float, float, float] | None = None
    region_m: tuple[float, float, float, float] | None = None
    text: str = ""

    @classmethod
    def from_truth(cls) -> Start:
        """Start at the first ground-truth row with a valid position and quaternion."""
        return cls(StartKind.TRUTH, text="gt")

    @classmethod
    def pose(cls, x_m: float, y_m: float, yaw_rad: float) -> Start:
        """Start at ``(x_m, y_m)`` with heading ``yaw_rad`` (radians; ``--init`` takes degrees); numbers
        only (a ``TypeError`` for a string or a bool), finite (an :class:`ArenalocError`); the heading
        is kept wrapped to (-pi, pi]."""
        values = (as_number(x_m, "x_m"), as_number(y_m, "y_m"), as_number(yaw_rad, "yaw_rad"))
        values = finite_pose(*values, where=f"start pose {values}")
        return cls(StartKind.POSE, pose_m_rad=values,
                   text=f"{values[0]:g},{values[1]:g},{math.degrees(values[2]):g}")

    @classmethod
    def blind(cls, region_m: tuple[float, float, float, float] | None = None) -> Start:
        """Search the start from the first ToF readings within ``region_m``, ``(x_min, x_max, y_min, y_max)``
        in metres (default: the config's ``init.blind_region_m``); a ``TypeError`` for anything but
        four numbers, an :class:`ArenalocError` for an empty box."""
        if region_m is not None:
            try:
                items = () if isinstance(region_m, (str, bytes)) else tuple(region_m)
            except TypeError:  # a number, or anything else that is not a sequence
                items = ()
            if len(items) != 4:
                raise TypeError(f"region_m must be four numbers (x_min, x_max, y_min, y_max) in metres, got {region_m!r}")
            x0, x1, y0, y1 = (as_number(v, "region_m") for v in items)
            if not (x0 < x1 and y0 < y1):
                raise ArenalocError(f"blind start region {items}: needs x_min < x_max and y_min < y_max")
            region_m = (x0, x1, y0, y1)
        return cls(StartKind.BLIND, region_m=region_m, text="blind")

    @classmethod
    def global_(cls) -> Start:
        """Search the start anywhere in the arena's free space, any heading
        (:mod:`arenaloc.estimator.globalloc`)."""
        return cls(StartKind.GLOBAL, text="global")

    @classmethod
    def parse(cls, text: str, config: EstimatorConfig | None = None) -> Start:
        """``gt``, ``blind``, ``global`` or ``X,Y,YAW`` (metres, metres, degrees) as a Start; checked when ``config`` is given."""
        if text == "gt":
            start = cls.from_truth()
        elif text == "blind":
            start = cls.blind()
        elif text == "global":
            start = cls.global_()
        else:
            start = cls(StartKind.POSE, pose_m_rad=parse_pose(text), text=text)
        if config is not None:
            start.check(config)
        return start

    @property
    def label(self) -> str:
        """``gt``, ``pose``, ``blind`` or ``global``: what a result says about how it started."""
        return self.kind.value

    def check(self, config: EstimatorConfig, *, arena: Arena | None = None) -> None:
        """Raise :class:`ArenalocError` if this start contradicts ``config.arena`` (see the module docstring;
        ``arena``: that arena when the caller has built it)."""
        from ..arena import Arena

        arena = arena if arena is not None else Arena.from_config(config.arena)
        if self.kind is StartKind.POSE:
            problem = start_pose_problem(self.pose_m_rad, config, arena)
            if problem is not None:
                raise ArenalocError(f"--init {self.text!r}: {problem}")
        elif self.kind is StartKind.BLIND:
            x0, x1, y0, y1 = self.region(config)
            outside = [(x, y) for x in (x0, x1) for y in (y0, y1) if not arena.contains(x, y)]
            if outside:
                where = "the blind start region" if self.region_m is not None else "[init] blind_region_m"
                raise ArenalocError(f"{where} ({x0:g}, {x1:g}, {y0:g}, {y1:g}) m reaches outside the arena walls "
                                    f"(corner {outside[0][0]:g}, {outside[0][1]:g})")

    def region(self, config: EstimatorConfig) -> tuple[float, float, float, float]:
        """The blind search's region: this start's own, or ``config.init.blind_region_m``."""
        return self.region_m if self.region_m is not None else tuple(config.init.blind_region_m)

    def region_warning(self, config: EstimatorConfig, pose: tuple[float, float, float],
                       edge_m: float = 0.01) -> str | None:
        """For a blind start, a warning when the pose its search found (``pose`` = x, y, yaw) lies on
        the edge of the search region or beyond it (within ``edge_m`` of an edge, or outside), else None.

        The search fits poses inside the region; a robot that started outside it is fitted to the
        nearest pose the region allows, which explains the first readings badly and starts the
        filter wrong (it then reports divergence, and relocalization searches that may stay
        ambiguous). Such a fit ends on the region's edge, or past it once its heading is refined.
        """
        if self.kind is not StartKind.BLIND:
            return None
        x0, x1, y0, y1 = self.region(config)
        x, y = pose[0], pose[1]
        if x0 + edge_m < x < x1 - edge_m and y0 + edge_m < y < y1 - edge_m:
            return None
        where = "the blind start region" if self.region_m is not None else "[init] blind_region_m"
        return (f"--init blind: the start found, ({x:.3f}, {y:.3f}) m, is on the edge of {where} ({x0:g}, {x1:g}, "
                f"{y0:g}, {y1:g}) m or outside it: the robot probably started outside the region, and the "
                "estimate may start wrong (widen the region, or use --init global)")

    def config_for_search(self, config: EstimatorConfig) -> EstimatorConfig:
        """``config`` with this start's blind region in ``init.blind_region_m`` (the search reads it there)."""
        if self.kind is not StartKind.BLIND or self.region_m is None:
            return config
        return config.model_copy(update={"init": config.init.model_copy(update={"blind_region_m": self.region_m})})


def parse_pose(text: str) -> tuple[float, float, float]:
    """``"X,Y,YAW"`` (metres, metres, degrees) as ``(x_m, y_m, yaw_rad)``, finite, the yaw in (-pi, pi]; where it may
    lie is :func:`start_pose_problem`'s to say (:meth:`Start.check`).

    Here, not beside the start search in :mod:`arenaloc.estimator.init`, so that checking
    ``--init`` imports no compiled code: ``arenaloc live`` checks it before it opens its source.
    """
    try:
        x, y, yaw = (float(v) for v in text.split(","))
    except ValueError:
        raise ArenalocError(f"--init {text!r}: expected gt, blind, global or X,Y,YAW (metres, metres, degrees)") from None
    return finite_pose(x, y, math.radians(yaw), where=f"--init {text!r}")  # a finite yaw is finite in radians


#: :func:`start_pose_problem`'s answer for a pose with a value that is not finite.
NOT_FINITE = "values must be finite"


def finite_pose(x_m: float, y_m: float, yaw_rad: float, *, where: str) -> tuple[float, float, float]:
    """``(x_m, y_m, yaw_rad)`` with the yaw wrapped to (-pi, pi], or an :class:`ArenalocError`
    ``"WHERE: values must be finite"``: the rule of :meth:`Start.pose` and :func:`parse_pose`, the
    two ways a start pose is given.

    Wrapped as the filter keeps its heading: from a heading of 1e306 rad it could never turn.
    """
    if not (math.isfinite(x_m) and math.isfinite(y_m) and math.isfinite(yaw_rad)):
        raise ArenalocError(f"{where}: {NOT_FINITE}")
    return x_m, y_m, float(wrap_rad(yaw_rad))


def start_pose_problem(pose: Sequence[float], config: EstimatorConfig, arena: Arena | None = None) -> str | None:
    """Why ``pose`` (x_m, y_m, yaw_rad[, frame_yaw_rad]) cannot start the filter in ``config``'s
    arena (``arena``: its walls, when the caller has built them), or None if it can.

    The one rule for a start pose, whoever gives it: ``--init X,Y,YAW`` (:meth:`Start.check`
    puts ``--init 'TEXT': `` before the answer) and a robot's ``pose`` line (``arenaloc live``
    does not use it, and says why in these words). Every value must be finite, and the position
    inside the walls ``arena.margin_m`` from every one of them: first within the walls' bounding
    box less the margin (the answer gives the ranges, which a typo or a pose in millimetres
    misses by far), then inside the outline, outside every obstacle and the margin from every
    wall (:meth:`arenaloc.arena.Arena.contains`: the bounding box passes the missing corner of
    an L-shaped arena).
    """
    from ..arena import Arena

    if not all(math.isfinite(v) for v in pose):
        return NOT_FINITE
    x, y = float(pose[0]), float(pose[1])
    arena = arena if arena is not None else Arena.from_config(config.arena)
    m = config.arena.margin_m
    x0, x1, y0, y1 = arena.bounds
    x0, x1, y0, y1 = x0 + m, x1 - m, y0 + m, y1 - m
    if not (x0 <= x <= x1 and y0 <= y <= y1):
        return (f"position outside the arena less its {m:g} m margin "
                f"(x {x0:.3f} to {x1:.3f} m, y {y0:.3f} to {y1:.3f} m)")
    if not arena.contains(x, y, m):
        return (f"position ({x:g}, {y:g}) m is not inside the arena walls less their {m:g} m margin "
                "(outside the walls, inside an obstacle or too near a wall)")
    return None


def as_start(init: Start | str, config: EstimatorConfig | None = None, *, arena: Arena | None = None) -> Start:
    """A :class:`Start` from a Start or the old string form (``gt``, ``blind``, ``X,Y,YAW``),
    checked against ``config`` (its arena ``arena`` when the caller has built it) when given."""
    if isinstance(init, Start):
        if config is not None:
            init.check(config, arena=arena)
        return init
    if isinstance(init, str):
        return Start.parse(init, config)
    raise TypeError(f"start must be a Start or a string, got {type(init).__name__}")
