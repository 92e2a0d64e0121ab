"""Many rays cast at once against the walls, by the filter's own ray cast.

:func:`cast_rays` runs :func:`arenaloc.estimator.models.ray_cast_walls` (the range and its
derivatives the filter predicts a ToF reading with) over arrays of rays in one compiled loop, and
adds which wall each ray hit. :func:`arenaloc.arena.ray_casts` is its public face, for the
simulator, the rangefinder calibration, the observability figures and the live view's beam end at
the map's wall: one wall-intersection test for all of them and the filter, not a NumPy copy of it.
(:meth:`arenaloc.arena.Arena.contains` counts a point's wall crossings in NumPy: it answers
`--init`'s check before any compiled code is loaded.)
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from .models import ray_cast_walls, wall_hit


@njit(cache=True)
def _cast_into(walls, px, py, theta, range_m, wall, d_xy, d_theta, cos_incidence):  # noqa: ANN001, ANN202 - compiled
    """:func:`cast_rays`' loop, into the output arrays."""
    for i in range(px.size):
        r, dx, dy, dth, cos_inc = ray_cast_walls(walls, px[i], py[i], theta[i])
        range_m[i], d_xy[i, 0], d_xy[i, 1], d_theta[i], cos_incidence[i] = r, dx, dy, dth, cos_inc
        wall[i] = -1
        if r < math.inf:
            # The first wall at that range is the one ray_cast_walls kept (it keeps a strictly
            # nearer one only): the same test on the same direction gives the same number.
            ux, uy = math.cos(theta[i]), math.sin(theta[i])
            for w in range(walls.shape[0]):
                if wall_hit(walls, w, px[i], py[i], ux, uy) == r:
                    wall[i] = w
                    break


def cast_rays(walls: np.ndarray, px: np.ndarray, py: np.ndarray,
              theta: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Cast rays from ``(px[i], py[i])`` at angles ``theta[i]`` [rad] (broadcast together, flattened)
    against ``walls`` (W, 4) of segments ``x0, y0, x1, y1``.

    Returns ``(range_m, wall, d_range_d_xy, d_range_d_theta, cos_incidence)``, shapes (N,), (N,)
    int, (N, 2), (N,), (N,): per ray what :func:`~arenaloc.estimator.models.ray_cast_walls` returns,
    and the index of the wall hit; a ray that meets no wall has range inf, wall -1 and zeros.
    """
    # Writable float copies: numba types a read-only array (an Arena's walls, a broadcast view) apart
    # and would compile the loop again for it.
    walls = np.array(walls, dtype=float).reshape(-1, 4)
    px, py, theta = (np.array(v, dtype=float).reshape(-1) for v in np.broadcast_arrays(px, py, theta))
    n = px.size
    range_m, wall, d_xy = np.empty(n), np.empty(n, dtype=np.int64), np.empty((n, 2))
    d_theta, cos_incidence = np.empty(n), np.empty(n)
    _cast_into(walls, px, py, theta, range_m, wall, d_xy, d_theta, cos_incidence)
    return range_m, wall, d_xy, d_theta, cos_incidence
