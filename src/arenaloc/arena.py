"""The arena map: wall segments, and ray casting against them with analytic derivatives.

A ray from point ``p`` in direction ``u = (cos theta, sin theta)`` meets the line of a wall
segment from ``A`` to ``B`` (normal ``n = (-(By - Ay), Bx - Ax)``) at range

    s = n . (A - p) / (n . u)

which is differentiable in ``p`` and ``theta``:

    ds/dp     = -n / (n . u)
    ds/dtheta = -s (n . u') / (n . u),    u' = (-sin theta, cos theta).

The measured range is the smallest positive ``s`` whose hit point lies on a segment. Holes in a
wall are gaps between segments: a beam through a hole sees the next wall behind it.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .config import ArenaConfig


def _polygon_sides(vertices: np.ndarray) -> np.ndarray:
    """The sides ``x0, y0, x1, y1`` of a closed polygon, (V, 4)."""
    v = np.asarray(vertices, dtype=float).reshape(-1, 2)
    return np.hstack([v, np.roll(v, -1, axis=0)])


def _inside_polygon(vertices: np.ndarray, x: float, y: float) -> bool:
    """Even-odd rule: a ray from ``(x, y)`` towards +x crosses the polygon's sides an odd number of times."""
    v = np.asarray(vertices, dtype=float)
    x0, y0 = v[:, 0], v[:, 1]
    x1, y1 = np.roll(x0, -1), np.roll(y0, -1)
    straddles = (y0 > y) != (y1 > y)
    with np.errstate(divide="ignore", invalid="ignore"):
        x_cross = x0 + (y - y0) * (x1 - x0) / (y1 - y0)
    return bool(np.count_nonzero(straddles & (x < x_cross)) % 2)


def distance_to_walls(walls: np.ndarray, x: float, y: float) -> float:
    """Distance from ``(x, y)`` to the nearest point of any wall segment [m] (inf without walls)."""
    if walls.shape[0] == 0:
        return float("inf")
    a, e = walls[:, 0:2], walls[:, 2:4] - walls[:, 0:2]
    p = np.array([x, y])
    length2 = np.einsum("ij,ij->i", e, e)
    t = np.clip(np.einsum("ij,ij->i", p - a, e) / np.where(length2 > 0, length2, 1.0), 0.0, 1.0)
    nearest = a + t[:, None] * e
    return float(np.min(np.hypot(*(nearest - p).T)))


@dataclass(frozen=True)
class Arena:
    """Wall segments, shape (W, 4): ``x0, y0, x1, y1`` in metres; optionally the free space's polygons.

    ``outline`` (V, 2) is the outer wall as a closed polygon and ``obstacles`` polygons inside it;
    together they say where the robot can be (:meth:`contains`). Without an outline, the free
    space is the walls' bounding box.
    """

    walls: np.ndarray
    outline: np.ndarray | None = None
    obstacles: tuple[np.ndarray, ...] = ()

    def __post_init__(self) -> None:
        w = np.ascontiguousarray(self.walls, dtype=float).reshape(-1, 4)
        w.flags.writeable = False
        object.__setattr__(self, "walls", w)
        if self.outline is not None:
            o = np.ascontiguousarray(self.outline, dtype=float).reshape(-1, 2)
            o.flags.writeable = False
            object.__setattr__(self, "outline", o)
        polys = []
        for poly in self.obstacles:
            q = np.ascontiguousarray(poly, dtype=float).reshape(-1, 2)
            q.flags.writeable = False
            polys.append(q)
        object.__setattr__(self, "obstacles", tuple(polys))

    @classmethod
    def polygon(cls, outline: np.ndarray, obstacles: tuple[np.ndarray, ...] = (),
                extra_walls: np.ndarray | None = None) -> Arena:
        """An arena whose walls are the sides of ``outline`` and of each obstacle (plus ``extra_walls``)."""
        parts = [_polygon_sides(outline)] + [_polygon_sides(o) for o in obstacles]
        if extra_walls is not None and len(extra_walls):
            parts.append(np.asarray(extra_walls, dtype=float).reshape(-1, 4))
        return cls(np.vstack(parts), np.asarray(outline, dtype=float), tuple(obstacles))

    def contains(self, x_m: float, y_m: float, margin_m: float = 0.0) -> bool:
        """Whether ``(x_m, y_m)`` is free space at least ``margin_m`` from every wall.

        With an outline: inside it (even-odd rule), outside every obstacle, and ``margin_m`` from
        every wall segment. Without: inside the walls' bounding box shrunk by ``margin_m``.
        """
        if not (np.isfinite(x_m) and np.isfinite(y_m)):
            return False
        if self.outline is None:
            x0, x1, y0, y1 = self.bounds
            return x0 + margin_m <= x_m <= x1 - margin_m and y0 + margin_m <= y_m <= y1 - margin_m
        if not _inside_polygon(self.outline, x_m, y_m):
            return False
        if any(_inside_polygon(o, x_m, y_m) for o in self.obstacles):
            return False
        return margin_m <= 0 or distance_to_walls(self.walls, x_m, y_m) >= margin_m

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


def ray_cast(walls: np.ndarray, px: float, py: float, theta: float) -> RayHit:
    """Cast a ray from ``(px, py)`` at angle ``theta`` (rad) against ``walls`` (W, 4)."""
    u = np.array([np.cos(theta), np.sin(theta)])
    a = walls[:, 0:2]
    e = walls[:, 2:4] - a
    n = np.column_stack([-e[:, 1], e[:, 0]])
    nu = n @ u
    rel = a - np.array([px, py])
    with np.errstate(divide="ignore", invalid="ignore"):
        s = np.einsum("ij,ij->i", n, rel) / nu
        # Position of the hit along the segment, 0..1: cross(rel, u) / cross(u, e).
        along = (rel[:, 0] * u[1] - rel[:, 1] * u[0]) / (u[0] * e[:, 1] - u[1] * e[:, 0])
    ok = (np.abs(nu) > 1e-12) & (s > 0) & (along >= 0) & (along <= 1)
    if not ok.any():
        return RayHit(np.inf, -1, np.zeros(2), 0.0, 0.0)
    s_ok = np.where(ok, s, np.inf)
    k = int(np.argmin(s_ok))
    r = float(s_ok[k])
    dp = -n[k] / nu[k]
    du = np.array([-np.sin(theta), np.cos(theta)])
    dtheta = -r * float(n[k] @ du) / float(nu[k])
    cos_inc = abs(float(nu[k])) / float(np.hypot(*n[k]))
    return RayHit(r, k, dp, dtheta, cos_inc)
