"""The arena map: wall segments, and ray casting against them with analytic derivatives.

A ray from point ``p`` in direction ``u = (cos theta, sin theta)`` meets the line of a wall
segment from ``A`` to ``B`` (normal ``n = (-(By - Ay), Bx - Ax)``) at range

    s = n . (A - p) / (n . u)

which is differentiable in ``p`` and ``theta``:

    ds/dp     = -n / (n . u)
    ds/dtheta = -s (n . u') / (n . u),    u' = (-sin theta, cos theta).

The measured range is the smallest positive ``s`` whose hit point lies on a segment. Holes in a
wall are gaps between segments: a beam through a hole sees the next wall behind it. The cast is
the filter's own (:func:`arenaloc.estimator.models.ray_cast_walls`), which :func:`ray_casts` runs
over many rays.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .config import ArenaConfig, TofSensor


def _polygon_sides(vertices: np.ndarray) -> np.ndarray:
    """The sides ``x0, y0, x1, y1`` of a closed polygon, (V, 4)."""
    v = np.asarray(vertices, dtype=float).reshape(-1, 2)
    return np.hstack([v, np.roll(v, -1, axis=0)])


@dataclass(frozen=True)
class Arena:
    """Wall segments, shape (W, 4): ``x0, y0, x1, y1`` in metres."""

    walls: np.ndarray

    def __post_init__(self) -> None:
        w = np.ascontiguousarray(self.walls, dtype=float).reshape(-1, 4)
        w.flags.writeable = False
        object.__setattr__(self, "walls", w)

    @classmethod
    def polygon(cls, outline: np.ndarray, obstacles: tuple[np.ndarray, ...] = (),
                extra_walls: np.ndarray | None = None) -> Arena:
        """An arena whose walls are the sides of the closed polygon ``outline`` and of each obstacle
        polygon inside it (plus ``extra_walls``)."""
        parts = [_polygon_sides(outline)] + [_polygon_sides(o) for o in obstacles]
        if extra_walls is not None and len(extra_walls):
            parts.append(np.asarray(extra_walls, dtype=float).reshape(-1, 4))
        return cls(np.vstack(parts))

    @classmethod
    def rectangle(cls, x_min: float, x_max: float, y_min: float, y_max: float) -> Arena:
        """Four walls of an axis-aligned rectangle."""
        return cls(np.array([
            [x_min, y_min, x_max, y_min],
            [x_max, y_min, x_max, y_max],
            [x_max, y_max, x_min, y_max],
            [x_min, y_max, x_min, y_min],
        ]))

    @classmethod
    def from_config(cls, cfg: ArenaConfig) -> Arena:
        """The arena a config describes (outline and obstacles, explicit segments, or the rectangle of its bounds)."""
        if cfg.outline:
            return cls.polygon(np.array(cfg.outline, dtype=float), tuple(np.array(o, dtype=float) for o in cfg.obstacles),
                               np.array(cfg.walls, dtype=float).reshape(-1, 4))
        if cfg.walls:
            return cls(np.array(cfg.walls, dtype=float))
        return cls.rectangle(cfg.x_min_m, cfg.x_max_m, cfg.y_min_m, cfg.y_max_m)

    @property
    def bounds(self) -> tuple[float, float, float, float]:
        """Bounding box ``x_min, x_max, y_min, y_max`` of all walls."""
        xs = self.walls[:, [0, 2]]
        ys = self.walls[:, [1, 3]]
        return float(xs.min()), float(xs.max()), float(ys.min()), float(ys.max())

    def contains(self, x_m: float, y_m: float, margin_m: float = 0.0) -> bool:
        """Whether ``(x_m, y_m)`` is inside the walls (not inside an obstacle), ``margin_m`` from every wall.

        Even-odd rule: a ray from the point crosses the wall segments an odd number of times when
        the point is inside (the outer polygon once, each obstacle around it twice, so a point
        inside an obstacle counts even). Holes are gaps between segments, so one ray could slip
        out through a hole: the vote of eight rays at unrelated angles decides.
        """
        w = self.walls
        a, b = w[:, 0:2], w[:, 2:4]
        p = np.array([x_m, y_m], dtype=float)
        if margin_m > 0 and _distance_to_segments(p, a, b).min() < margin_m:
            return False
        # Crossings counted in NumPy, not by the compiled ray cast: `--init`'s up-front check
        # runs this, and must answer without loading numba (a mistyped pose is told in well under 1 s).
        inside = 0
        for theta in 0.3 + np.arange(8) * (2 * np.pi / 8 + 0.0137):
            u = np.array([np.cos(theta), np.sin(theta)])
            e = b - a
            rel = a - p
            den = u[0] * e[:, 1] - u[1] * e[:, 0]
            with np.errstate(divide="ignore", invalid="ignore"):
                s = (rel[:, 0] * e[:, 1] - rel[:, 1] * e[:, 0]) / den  # distance along the ray
                along = (rel[:, 0] * u[1] - rel[:, 1] * u[0]) / den  # position on the segment, 0..1
            hits = (np.abs(den) > 1e-12) & (s > 0) & (along >= 0) & (along < 1)
            inside += int(np.count_nonzero(hits)) % 2
        return inside > 4


def free_space_sides(cfg: ArenaConfig) -> int:
    """How many walls of :meth:`Arena.from_config` are sides of the outline and obstacle polygons
    (they come first); 0 for an arena of segments or bounds, which is kept inside its bounding box."""
    return len(cfg.outline) + sum(len(o) for o in cfg.obstacles) if cfg.outline else 0


def sensor_walls(walls: np.ndarray, cfg: ArenaConfig, sensors: tuple[TofSensor, ...]) -> np.ndarray:
    """The walls as each rangefinder sees them, (S, W, 4): ``walls`` with each of a sensor's
    ``wall_offsets`` moved into free space by its ``offset_m`` (a sensor that reads a wall 0.28 m
    short sees it 0.28 m closer; at incidence ``i`` the beam is then ``0.28 / cos i`` shorter).

    A moved wall is lengthened by its offset at both ends, so that a wall moved outwards still
    meets its neighbours (a wall moved inwards pokes out beyond them, where no beam comes from).
    Raises ValueError for a wall index beyond ``walls`` or a wall with free space on both sides.
    """
    walls = np.asarray(walls, dtype=float)
    out = np.repeat(walls[None], len(sensors), axis=0)
    if not any(s.wall_offsets for s in sensors):
        return out
    n_sides = free_space_sides(cfg)
    inward = inward_normals(walls, n_sides)
    if n_sides == 0:  # bounds or free segments: into the bounding box
        centre = np.array([(walls[:, 0].min() + walls[:, 2].max()) / 2, (walls[:, 1].min() + walls[:, 3].max()) / 2])
        for k, (x0, y0, x1, y1) in enumerate(walls):
            n = np.array([-(y1 - y0), x1 - x0]) / max(float(np.hypot(x1 - x0, y1 - y0)), 1e-12)
            inward[k] = n if n @ (centre - np.array([(x0 + x1) / 2, (y0 + y1) / 2])) > 0 else -n
    for i, sensor in enumerate(sensors):
        for w in sensor.wall_offsets:
            if w.wall >= len(walls):
                raise ValueError(f"tof.sensors[{i}] ({sensor.stream}): wall_offsets names wall {w.wall}, "
                                 f"but the arena has {len(walls)} walls (0 to {len(walls) - 1})")
            if not inward[w.wall].any():
                raise ValueError(f"tof.sensors[{i}] ({sensor.stream}): wall {w.wall} has free space on both sides, "
                                 "so 'closer' has no direction")
            x0, y0, x1, y1 = walls[w.wall]
            along = np.array([x1 - x0, y1 - y0]) / max(float(np.hypot(x1 - x0, y1 - y0)), 1e-12)
            shift, grow = w.offset_m * inward[w.wall], abs(w.offset_m) * along
            out[i, w.wall] = np.r_[np.array([x0, y0]) + shift - grow, np.array([x1, y1]) + shift + grow]
    return out


def inward_normals(walls: np.ndarray, n_sides: int) -> np.ndarray:
    """Unit normal of each wall pointing into free space, (W, 2); zero where free space is on both
    sides or neither (a partition, a wall in an obstacle): the keep-inside rule then pushes a point
    back to its own side.

    Decided by testing a point a micrometre either side of each wall's midpoint with the filter's
    own inside test (:func:`arenaloc.estimator.rules.in_free_space`), so the two always agree.
    """
    from .estimator.rules import in_free_space  # compiled; only polygon arenas need it

    out = np.zeros((len(walls), 2))
    if n_sides == 0:
        return out
    # A writable copy: numba types a read-only array apart, and would compile the test again for it.
    w = np.array(walls, dtype=float)
    for k, (x0, y0, x1, y1) in enumerate(w):
        length = float(np.hypot(x1 - x0, y1 - y0))
        if length <= 0:
            continue
        n = np.array([-(y1 - y0), x1 - x0]) / length
        mid = np.array([(x0 + x1) / 2, (y0 + y1) / 2])
        left, right = (in_free_space(*(mid + s * 1e-6 * n), w, n_sides, 0.0) for s in (1.0, -1.0))
        if left != right:
            out[k] = n if left else -n
    return out


def _distance_to_segments(p: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Distance from point ``p`` to each segment ``a[i]``-``b[i]``."""
    e = b - a
    t = np.clip(np.einsum("ij,ij->i", p - a, e) / np.maximum(np.einsum("ij,ij->i", e, e), 1e-300), 0.0, 1.0)
    return np.hypot(*(a + t[:, None] * e - p).T)


@dataclass(frozen=True)
class RayHit:
    """Result of a ray cast.

    Attributes
    ----------
    range_m : float
        Distance along the ray to the nearest wall (inf if none is hit).
    wall : int
        Index of the wall hit (-1 if none).
    d_range_d_xy : ndarray, shape (2,)
        Derivative of the range with respect to the ray origin.
    d_range_d_theta : float
        Derivative of the range with respect to the ray direction angle.
    cos_incidence : float
        Cosine of the angle between the ray and the wall normal (1 = head on).
    """

    range_m: float
    wall: int
    d_range_d_xy: np.ndarray
    d_range_d_theta: float
    cos_incidence: float


@dataclass(frozen=True)
class RayHits:
    """Results of :func:`ray_casts`: the fields of :class:`RayHit`, one row per ray.

    ``range_m`` (N,), ``wall`` (N,) int, ``d_range_d_xy`` (N, 2), ``d_range_d_theta`` (N,),
    ``cos_incidence`` (N,); a ray that meets no wall has range inf, wall -1 and zeros.
    """

    range_m: np.ndarray
    wall: np.ndarray
    d_range_d_xy: np.ndarray
    d_range_d_theta: np.ndarray
    cos_incidence: np.ndarray


def ray_casts(walls: np.ndarray, px: np.ndarray, py: np.ndarray, theta: np.ndarray) -> RayHits:
    """Cast rays from ``(px[i], py[i])`` at angles ``theta[i]`` (rad) against ``walls`` (W, 4),
    all at once (the model in the module docstring).

    The filter's own ray cast, :func:`arenaloc.estimator.models.ray_cast_walls`, over every ray
    (:func:`arenaloc.estimator.raycast.cast_rays`): what is simulated, calibrated, drawn and
    predicted meets the walls by one test.
    """
    from .estimator.raycast import cast_rays  # compiled: imported when a ray is cast, not with the map

    return RayHits(*cast_rays(walls, px, py, theta))


def ray_cast(walls: np.ndarray, px: float, py: float, theta: float) -> RayHit:
    """Cast one ray from ``(px, py)`` at angle ``theta`` (rad) against ``walls`` (W, 4) (:func:`ray_casts`)."""
    h = ray_casts(walls, px, py, theta)
    return RayHit(float(h.range_m[0]), int(h.wall[0]), h.d_range_d_xy[0], float(h.d_range_d_theta[0]),
                  float(h.cos_incidence[0]))
