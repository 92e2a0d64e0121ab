"""Robot trajectories for the simulator: smooth, limited, inside the arena.

A trajectory is a pose ``(x, y, yaw)`` as a function of physical time, built from knots that fix
the pose, its velocity and its acceleration; between knots each coordinate is the quintic that
matches both ends (:class:`scipy.interpolate.BPoly`), so position, velocity and acceleration are
continuous everywhere and jerk is bounded. A move between two poses at rest is the
minimum-jerk profile ``s(u) = 10 u^3 - 15 u^4 + 6 u^5``, whose peak speed is ``1.875 D / T``
and peak acceleration ``5.774 D / T^2`` for a distance ``D`` covered in ``T``.

The mecanum base can strafe, so heading and direction of travel are independent. Every
generator starts and ends with the robot standing still (about 2 s), keeps it at least
``Limits.wall_margin_m`` from the walls, and respects :class:`Limits`. Generators take a
:class:`numpy.random.Generator` for their random choices (speeds, pauses, small offsets of the
start pose), so a seed fixes the trajectory.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from functools import cached_property

import numpy as np
from scipy.interpolate import BPoly

from ..arena import Arena
from ..errors import ArenalocError

#: Rate of the sampled trajectory [Hz] (the logs' row rate).
SAMPLE_RATE_HZ = 200.0

#: Peak speed / (distance / duration) of a minimum-jerk move.
_MJ_PEAK_SPEED = 1.875
#: Peak acceleration / (distance / duration^2) of a minimum-jerk move.
_MJ_PEAK_ACCEL = 10.0 / math.sqrt(3.0)

#: Where the real runs start: near the south wall, facing it.
START_POSE = (0.0, -0.95, -math.pi / 2)


def _frozen(a: np.ndarray) -> np.ndarray:
    a = np.ascontiguousarray(a, dtype=float)
    a.flags.writeable = False
    return a


@dataclass(frozen=True)
class Limits:
    """Physical limits of the robot's motion and of where it may go.

    Attributes
    ----------
    speed_mps : float
        Largest speed over ground [m/s].
    accel_mps2 : float
        Largest acceleration magnitude [m/s^2].
    yaw_rate_radps : float
        Largest turn rate [rad/s].
    yaw_accel_radps2 : float
        Largest angular acceleration [rad/s^2].
    arena_half_m : float
        Walls at ``x, y = +-arena_half_m`` [m].
    wall_margin_m : float
        Smallest distance of the robot centre from a wall [m].
    """

    speed_mps: float = 0.7
    accel_mps2: float = 1.5
    yaw_rate_radps: float = 1.5
    yaw_accel_radps2: float = 3.0
    arena_half_m: float = 1.2
    wall_margin_m: float = 0.2

    def __post_init__(self) -> None:
        for name in ("speed_mps", "accel_mps2", "yaw_rate_radps", "yaw_accel_radps2", "arena_half_m"):
            if not getattr(self, name) > 0:
                raise ArenalocError(f"motion limit {name} must be positive, got {getattr(self, name)}")
        if not 0 <= self.wall_margin_m < self.arena_half_m:
            raise ArenalocError(f"wall_margin_m must be in [0, arena_half_m), got {self.wall_margin_m}")

    @property
    def reach_m(self) -> float:
        """Largest ``|x|`` or ``|y|`` of the robot centre [m]."""
        return self.arena_half_m - self.wall_margin_m

    def move_time_s(self, distance_m: float, turn_rad: float) -> float:
        """Shortest duration of a minimum-jerk move of ``distance_m`` and ``turn_rad`` at rest ends."""
        d, r = abs(distance_m), abs(turn_rad)
        return max(
            _MJ_PEAK_SPEED * d / self.speed_mps,
            math.sqrt(_MJ_PEAK_ACCEL * d / self.accel_mps2),
            _MJ_PEAK_SPEED * r / self.yaw_rate_radps,
            math.sqrt(_MJ_PEAK_ACCEL * r / self.yaw_accel_radps2),
            1e-3,
        )


@dataclass(frozen=True, eq=False)
class Knots:
    """Knots of a piecewise-quintic path in ``(x, y, yaw)``.

    Attributes
    ----------
    t_s : ndarray (K,)
        Strictly increasing knot times [s].
    pose : ndarray (K, 3)
        ``x, y`` [m] and unwrapped ``yaw`` [rad] at each knot.
    velocity : ndarray (K, 3)
        Their first derivatives (world frame) [m/s, m/s, rad/s].
    accel : ndarray (K, 3)
        Their second derivatives [m/s^2, m/s^2, rad/s^2].
    """

    t_s: np.ndarray
    pose: np.ndarray
    velocity: np.ndarray
    accel: np.ndarray

    def __post_init__(self) -> None:
        t = np.asarray(self.t_s, dtype=float).reshape(-1)
        shapes = [np.shape(a) for a in (self.pose, self.velocity, self.accel)]
        if t.size < 2 or any(s != (t.size, 3) for s in shapes):
            raise ValueError(f"knots need K >= 2 times and (K, 3) pose/velocity/accel, got {t.size} and {shapes}")
        if np.any(np.diff(t) <= 0):
            raise ValueError("knot times must be strictly increasing")
        object.__setattr__(self, "t_s", _frozen(t))
        for name in ("pose", "velocity", "accel"):
            object.__setattr__(self, name, _frozen(getattr(self, name)))

    @cached_property
    def _polys(self) -> tuple[BPoly, ...]:
        return tuple(
            BPoly.from_derivatives(self.t_s, np.stack([self.pose[:, j], self.velocity[:, j], self.accel[:, j]], axis=1))
            for j in range(3)
        )

    def evaluate(self, t_s: np.ndarray, nu: int = 0) -> np.ndarray:
        """The ``nu``-th derivative of ``(x, y, yaw)`` at times ``t_s`` (clamped to the knot span), shape (N, 3)."""
        t = np.clip(np.asarray(t_s, dtype=float), self.t_s[0], self.t_s[-1])
        return np.stack([p(t, nu) for p in self._polys], axis=-1)


@dataclass(frozen=True, eq=False)
class Trajectory:
    """A robot trajectory sampled at given times (200 Hz from the generators).

    Velocities and accelerations are world-frame derivatives. Use :meth:`at` for other times.

    Attributes
    ----------
    t_s : ndarray (N,)
        Physical time [s], starting at 0.
    x, y : ndarray (N,)
        Position of the robot centre [m].
    yaw : ndarray (N,)
        Heading, counter-clockwise from world +x, unwrapped [rad].
    vx, vy : ndarray (N,)
        World-frame velocity [m/s].
    ax, ay : ndarray (N,)
        World-frame acceleration [m/s^2].
    yaw_rate : ndarray (N,)
        [rad/s].
    yaw_accel : ndarray (N,)
        [rad/s^2].
    knots : Knots
        The path itself.
    name : str
        Generator that made it.
    """

    t_s: np.ndarray
    x: np.ndarray
    y: np.ndarray
    yaw: np.ndarray
    vx: np.ndarray
    vy: np.ndarray
    ax: np.ndarray
    ay: np.ndarray
    yaw_rate: np.ndarray
    yaw_accel: np.ndarray
    knots: Knots = field(repr=False)
    name: str = ""

    def __post_init__(self) -> None:
        for name in ("t_s", "x", "y", "yaw", "vx", "vy", "ax", "ay", "yaw_rate", "yaw_accel"):
            object.__setattr__(self, name, _frozen(np.asarray(getattr(self, name), dtype=float).reshape(-1)))

    @classmethod
    def from_knots(cls, knots: Knots, t_s: np.ndarray | None = None, name: str = "") -> Trajectory:
        """Sample a path at ``t_s`` (default: 200 Hz over the knots' span)."""
        if t_s is None:
            n = int(math.floor((knots.t_s[-1] - knots.t_s[0]) * SAMPLE_RATE_HZ + 1e-9)) + 1
            t_s = knots.t_s[0] + np.arange(n) / SAMPLE_RATE_HZ
        t_s = np.asarray(t_s, dtype=float).reshape(-1)
        p, v, a = (knots.evaluate(t_s, nu) for nu in range(3))
        return cls(t_s, p[:, 0], p[:, 1], p[:, 2], v[:, 0], v[:, 1], a[:, 0], a[:, 1], v[:, 2], a[:, 2],
                   knots, name)

    def at(self, t_s: np.ndarray) -> Trajectory:
        """The same path sampled at ``t_s`` (times outside the path hold its end poses)."""
        return Trajectory.from_knots(self.knots, t_s, self.name)

    @property
    def duration_s(self) -> float:
        """Length of the path [s]."""
        return float(self.knots.t_s[-1] - self.knots.t_s[0])

    @property
    def speed_mps(self) -> np.ndarray:
        """Speed over ground [m/s]."""
        return np.hypot(self.vx, self.vy)

    def body_velocity(self) -> tuple[np.ndarray, np.ndarray]:
        """Velocity in the body frame: forward and left [m/s]."""
        c, s = np.cos(self.yaw), np.sin(self.yaw)
        return c * self.vx + s * self.vy, -s * self.vx + c * self.vy

    def body_accel(self) -> tuple[np.ndarray, np.ndarray]:
        """Acceleration of the robot centre in the body frame: forward and left [m/s^2]."""
        c, s = np.cos(self.yaw), np.sin(self.yaw)
        return c * self.ax + s * self.ay, -s * self.ax + c * self.ay

    def extremes(self) -> dict[str, float]:
        """Largest speed, acceleration, yaw rate, yaw acceleration, ``|x|``, ``|y|`` of the samples."""
        return {
            "speed_mps": float(self.speed_mps.max()),
            "accel_mps2": float(np.hypot(self.ax, self.ay).max()),
            "yaw_rate_radps": float(np.abs(self.yaw_rate).max()),
            "yaw_accel_radps2": float(np.abs(self.yaw_accel).max()),
            "abs_x_m": float(np.abs(self.x).max()),
            "abs_y_m": float(np.abs(self.y).max()),
        }

    def violations(self, limits: Limits, tolerance: float = 1e-6) -> list[str]:
        """Which of ``limits`` the samples break (empty when none)."""
        e = self.extremes()
        out = [f"{k} {e[k]:.3f} > {getattr(limits, k):.3f}"
               for k in ("speed_mps", "accel_mps2", "yaw_rate_radps", "yaw_accel_radps2")
               if e[k] > getattr(limits, k) * (1 + tolerance)]
        for k in ("abs_x_m", "abs_y_m"):
            if e[k] > limits.reach_m + tolerance:
                out.append(f"{k} {e[k]:.3f} > {limits.reach_m:.3f} (closer than {limits.wall_margin_m} m to a wall)")
        return out


# --------------------------------------------------------------------------------------------
# Rest-to-rest plans: a list of holds and minimum-jerk moves, fitted to a duration.


@dataclass(frozen=True)
class _Step:
    """One step of a rest-to-rest plan: the pose at its end and how long it takes."""

    pose: tuple[float, float, float]
    duration_s: float
    min_duration_s: float
    scalable: bool


@dataclass(frozen=True)
class _Plan:
    """Poses at rest joined by minimum-jerk moves (immutable; ``then_*`` return new plans)."""

    start: tuple[float, float, float]
    limits: Limits
    steps: tuple[_Step, ...] = ()

    @property
    def pose(self) -> tuple[float, float, float]:
        return self.steps[-1].pose if self.steps else self.start

    def then_hold(self, duration_s: float, scalable: bool = True) -> _Plan:
        return _Plan(self.start, self.limits, self.steps + (_Step(self.pose, duration_s, 0.0, scalable),))

    def then_move(self, x: float | None = None, y: float | None = None, yaw: float | None = None,
                  speed_mps: float | None = None, yaw_rate_radps: float | None = None) -> _Plan:
        """Move at rest ends to a new pose (unchanged coordinates default to the current ones).

        The duration gives the requested peak speed / turn rate (the slower of the two), but never
        less than the limits allow.
        """
        x0, y0, yaw0 = self.pose
        x1 = x0 if x is None else x
        y1 = y0 if y is None else y
        yaw1 = yaw0 if yaw is None else yaw
        d, r = math.hypot(x1 - x0, y1 - y0), abs(yaw1 - yaw0)
        t_min = self.limits.move_time_s(d, r)
        t = t_min
        if speed_mps is not None:
            t = max(t, _MJ_PEAK_SPEED * d / speed_mps)
        if yaw_rate_radps is not None:
            t = max(t, _MJ_PEAK_SPEED * r / yaw_rate_radps)
        return _Plan(self.start, self.limits, self.steps + (_Step((x1, y1, yaw1), t, t_min, True),))

    def knots(self, duration_s: float | None = None, what: str = "trajectory") -> Knots:
        """Knots of the plan; with ``duration_s``, scalable steps are stretched to fill it exactly."""
        fixed = sum(s.duration_s for s in self.steps if not s.scalable)
        free = sum(s.duration_s for s in self.steps if s.scalable)
        k = 1.0
        if duration_s is not None:
            if not duration_s > fixed:
                raise ArenalocError(f"{what}: duration {duration_s:g} s is too short (at least {fixed + 1:g} s)")
            k = (duration_s - fixed) / free
            k_min = max([s.min_duration_s / s.duration_s for s in self.steps if s.scalable and s.duration_s > 0]
                        + [0.0])
            if k < k_min * (1 - 1e-9):
                shortest = fixed + k_min * free
                raise ArenalocError(f"{what}: duration {duration_s:g} s is too short for the robot's limits "
                                    f"(at least {math.ceil(shortest * 10) / 10:g} s)")
        times, poses = [0.0], [self.start]
        for s in self.steps:
            dt = s.duration_s * (k if s.scalable else 1.0)
            if dt <= 0:
                continue
            times.append(times[-1] + dt)
            poses.append(s.pose)
        zeros = np.zeros((len(times), 3))
        return Knots(np.array(times), np.array(poses, dtype=float), zeros, zeros.copy())


def _start_pose(rng: np.random.Generator, jitter: bool) -> tuple[float, float, float]:
    x, y, yaw = START_POSE
    if not jitter:
        return x, y, yaw
    return (x + rng.uniform(-0.03, 0.03), y + rng.uniform(-0.02, 0.02), yaw + math.radians(rng.uniform(-3.0, 3.0)))


def _checked(knots: Knots, limits: Limits, name: str) -> Trajectory:
    traj = Trajectory.from_knots(knots, name=name)
    bad = traj.violations(limits)
    if bad:  # a generator bug, not a user error: the plans are built within the limits
        raise AssertionError(f"{name} trajectory breaks the limits: {'; '.join(bad)}")
    return traj


# --------------------------------------------------------------------------------------------
# Generators


def stationary(rng: np.random.Generator, duration_s: float | None = None, pose: tuple[float, float, float] = START_POSE,
               limits: Limits = Limits()) -> Trajectory:
    """The robot standing still at ``pose`` (default: the start pose near the south wall).

    Parameters
    ----------
    rng : numpy.random.Generator
        Unused (kept for a uniform generator signature).
    duration_s : float, optional
        Length [s]; default 20.
    pose : (x_m, y_m, yaw_rad)
        Where it stands.
    limits : Limits
        Checked: the pose must keep the wall margin.
    """
    del rng
    duration = 20.0 if duration_s is None else float(duration_s)
    if not duration > 0:
        raise ArenalocError(f"stationary: duration must be positive, got {duration:g} s")
    knots = _Plan(tuple(float(v) for v in pose), limits).then_hold(duration).knots()
    return _checked(knots, limits, "stationary")


def straight(rng: np.random.Generator, duration_s: float | None = None, laps: int = 1, far_y_m: float = 0.6,
             speed_mps: float = 0.6, limits: Limits = Limits()) -> Trajectory:
    """Task 1: from the start near the south wall, drive straight (backwards) to ``far_y_m`` and back.

    The robot keeps facing the south wall (yaw about -90 deg) and so drives backwards on the way
    out and forwards on the way back, stopping at each end, with a few centimetres of sideways
    drift as the real runs have.

    Parameters
    ----------
    rng : numpy.random.Generator
        Source of the small random offsets and speeds.
    duration_s : float, optional
        Total length [s]; the moves and pauses are time-scaled to fill it (about 15 s per lap
        when not given).
    laps : int
        Out-and-back trips.
    far_y_m : float
        Turning point [m].
    speed_mps : float
        Nominal peak speed of each leg [m/s] (each leg varies by +-10 %).
    limits : Limits
        Motion limits.
    """
    if laps < 1:
        raise ArenalocError(f"straight: laps must be at least 1, got {laps}")
    x0, y0, yaw0 = _start_pose(rng, jitter=True)
    far = min(far_y_m, limits.reach_m)
    plan = _Plan((x0, y0, yaw0), limits).then_hold(2.0, scalable=False)
    for _ in range(laps):
        drift = rng.uniform(-0.08, 0.08)
        plan = plan.then_move(x=x0 + drift, y=far + rng.uniform(-0.05, 0.0),
                              yaw=yaw0 + math.radians(rng.uniform(-1.5, 1.5)),
                              speed_mps=speed_mps * rng.uniform(0.9, 1.1))
        plan = plan.then_hold(rng.uniform(0.8, 1.5))
        plan = plan.then_move(x=x0 + rng.uniform(-0.03, 0.03), y=y0 + rng.uniform(0.0, 0.1),
                              yaw=yaw0 + math.radians(rng.uniform(-1.5, 1.5)),
                              speed_mps=speed_mps * rng.uniform(0.9, 1.1))
        plan = plan.then_hold(rng.uniform(0.5, 1.0))
    plan = plan.then_hold(1.5, scalable=False)
    return _checked(plan.knots(duration_s, "straight"), limits, "straight")


#: Length of one circuit lap at its natural pace [s]: a longer circuit drives more laps (see
#: :func:`circuit`) rather than one lap slowed down.
CIRCUIT_LAP_S = 45.0


def circuit(rng: np.random.Generator, duration_s: float | None = None, half_size_m: float = 0.75,
            limits: Limits = Limits(), laps: int | None = None) -> Trajectory:
    """Task 2: a loop around the arena with 90-degree turns on the spot and varying speed.

    From the start near the south wall (facing it) the robot turns to face east, drives to the
    south-east corner, turns north and drives up the east side, strafes along the north side,
    turns to face west, strafes down the west side, drives backwards to the start and turns to
    face the south wall again: forward, backward and sideways legs, four left turns, each leg at
    its own peak speed (0.45-0.7 m/s) and turn rate (0.7-1.1 rad/s, as the real runs), short pauses between.

    Parameters
    ----------
    rng : numpy.random.Generator
        Source of speeds, pauses and small corner offsets.
    duration_s : float, optional
        Total length [s]; moves and pauses are time-scaled to fill it (about 45 s per lap when
        not given; shorter than the limits allow raises :class:`~arenaloc.errors.ArenalocError`).
    half_size_m : float
        Half the side of the loop [m] (the south leg runs along the start's y).
    limits : Limits
        Motion limits.
    laps : int, optional
        Loops around the arena, one after the other. By default one per :data:`CIRCUIT_LAP_S` of
        ``duration_s`` (at least one): a 1 h circuit is 80 laps at the real runs' pace, not one
        lap stretched to turns of 0.02 rad/s that no gyro tells from standing still.
    """
    if laps is None:
        laps = 1 if duration_s is None else max(1, round(duration_s / CIRCUIT_LAP_S))
    if laps < 1:
        raise ArenalocError(f"circuit: laps must be at least 1, got {laps}")
    x0, y0, yaw0 = _start_pose(rng, jitter=True)
    h = min(half_size_m, limits.reach_m - 0.05)

    def corner() -> float:
        return h + rng.uniform(-0.05, 0.05)

    def pause(p: _Plan) -> _Plan:
        return p.then_hold(rng.uniform(0.2, 0.6))

    def leg() -> float:
        return rng.uniform(0.45, 0.7)

    def turn() -> float:
        return rng.uniform(0.7, 1.1)

    q = math.pi / 2
    p = _Plan((x0, y0, yaw0), limits).then_hold(2.0, scalable=False)
    for lap in range(laps):
        yaw = yaw0 + 4 * q * lap  # the heading at the lap's start: each lap turns once around
        if lap > 0:
            p = pause(p)
        p = pause(p.then_move(yaw=yaw + q, yaw_rate_radps=turn()))            # face east
        p = pause(p.then_move(x=corner(), speed_mps=leg()))                     # forward, east
        p = pause(p.then_move(yaw=yaw + 2 * q, yaw_rate_radps=turn()))        # face north
        p = pause(p.then_move(y=corner(), speed_mps=leg()))                     # forward, north
        p = pause(p.then_move(x=-corner(), speed_mps=leg()))                    # strafe left, west
        p = pause(p.then_move(yaw=yaw + 3 * q, yaw_rate_radps=turn()))        # face west
        p = pause(p.then_move(y=y0 + rng.uniform(-0.02, 0.05), speed_mps=leg()))  # strafe left, south
        p = pause(p.then_move(x=x0 + rng.uniform(-0.05, 0.05), speed_mps=leg()))  # backwards, east
        p = p.then_move(yaw=yaw + 4 * q, yaw_rate_radps=turn())                # face the south wall
    p = p.then_hold(2.0, scalable=False)
    return _checked(p.knots(duration_s, "circuit"), limits, "circuit")


#: Where :func:`vibrating_stop` stops (x, y [m]), facing south: its side beams meet the east and
#: west walls, and its back beam, pointing north, passes through the hole the scenario puts in the
#: north wall there (:data:`arenaloc.simulation.scenarios.SCENARIOS`).
VIBRATING_STOP_XY = (0.4, 0.2)


def vibrating_stop(rng: np.random.Generator, duration_s: float | None = None, stop_s: float = 2.0,
                   speed_mps: float = 0.5, limits: Limits = Limits()) -> Trajectory:
    """A diagonal drive to a stop where the position along y is seen by no beam, and on.

    Facing the south wall all the way (the side beams on the east and west walls, the back beam
    on the north wall), the robot drives from the start near the south wall diagonally
    (backwards and sideways) to :data:`VIBRATING_STOP_XY`, stands there ``stop_s`` seconds,
    strafes 0.5 m west and stands again. With the scenario's hole in the north wall behind the
    stop, the back beam sees the
    outer wall there (a reading the filter's map cannot explain): during the stop only the side
    beams, which say nothing of motion along y, are explained, so whatever y velocity the filter
    kept from the drive integrates unless the stillness detector fires. With the scenario's
    powered-motor vibration it must fire without the quiet IMU of a robot at rest.

    Parameters
    ----------
    rng : numpy.random.Generator
        Source of the small offsets of the start pose (as the real runs') and of the moves' speeds (+-10 %).
    duration_s : float, optional
        Total length [s]; the moves and the stops between them are time-scaled to fill it (about
        12 s when not given); the first and last 2 s of standing are not.
    stop_s : float
        How long the robot stands at the stop [s].
    speed_mps : float
        Peak speed of the moves [m/s].
    limits : Limits
        Motion limits.
    """
    if not stop_s > 0:
        raise ArenalocError(f"vibrating_stop: stop_s must be positive, got {stop_s:g} s")
    x0, y0, yaw0 = _start_pose(rng, jitter=True)
    xs, ys = VIBRATING_STOP_XY
    plan = _Plan((x0, y0, yaw0), limits).then_hold(2.0, scalable=False)
    plan = plan.then_move(x=xs, y=ys, speed_mps=speed_mps * rng.uniform(0.9, 1.1)).then_hold(stop_s)
    plan = plan.then_move(x=xs - 0.5, speed_mps=speed_mps * rng.uniform(0.9, 1.1))
    plan = plan.then_hold(2.0, scalable=False)
    return _checked(plan.knots(duration_s, "vibrating_stop"), limits, "vibrating_stop")


def spin(rng: np.random.Generator, duration_s: float | None = None, turns: float = 5.0,
         yaw_rate_radps: float = 0.8, center: tuple[float, float] = (0.0, 0.0), clockwise: bool = True,
         limits: Limits = Limits()) -> Trajectory:
    """Turning on the spot (as the calibration log ``calib1_rotate``, near the arena centre).

    Still for 2 s, a smooth ramp up to ``yaw_rate_radps``, ``turns`` full turns in all, a ramp down,
    still for 2 s.

    Parameters
    ----------
    rng : numpy.random.Generator
        Source of the small offsets of the centre and start heading.
    duration_s : float, optional
        Total length [s]; sets the cruise rate (at most the limit) when given.
    turns : float
        Number of turns.
    yaw_rate_radps : float
        Cruise turn rate when ``duration_s`` is not given [rad/s].
    center : (x_m, y_m)
        Where it turns.
    clockwise : bool
        Turn direction (the real log turns clockwise).
    limits : Limits
        Motion limits.
    """
    if not turns > 0:
        raise ArenalocError(f"spin: turns must be positive, got {turns}")
    angle = 2 * math.pi * turns
    x0 = center[0] + rng.uniform(-0.02, 0.02)
    y0 = center[1] + rng.uniform(-0.02, 0.02)
    yaw0 = math.radians(rng.uniform(-10.0, 10.0))
    still = 2.0
    # A quintic ramp from rest to rate w over tr (zero angular acceleration at both ends) has the
    # smoothstep rate w (3u^2 - 2u^3), peak angular acceleration 1.5 w / tr, and turns w tr / 2.
    # The ramp is sized for the top rate at 80 % of the angular-acceleration limit.
    tr = max(0.3, 1.5 * limits.yaw_rate_radps / (0.8 * limits.yaw_accel_radps2))
    if duration_s is None:
        w = min(yaw_rate_radps, limits.yaw_rate_radps)
    else:
        moving = float(duration_s) - 2 * still
        w = angle / (moving - tr) if moving > tr else math.inf
        if w > limits.yaw_rate_radps:
            need = 2 * still + tr + angle / limits.yaw_rate_radps
            raise ArenalocError(f"spin: duration {duration_s:g} s is too short for {turns:g} turns "
                                f"(at least {math.ceil(need * 10) / 10:g} s)")
    cruise = angle / w - tr  # the two ramps together turn w * tr
    sign = -1.0 if clockwise else 1.0
    if cruise <= 0:  # too little to turn for a cruise: one minimum-jerk turn
        plan = _Plan((x0, y0, yaw0), limits).then_hold(still, scalable=False)
        plan = plan.then_move(yaw=yaw0 + sign * angle, yaw_rate_radps=w).then_hold(still, scalable=False)
        return _checked(plan.knots(duration_s, "spin"), limits, "spin")
    t = np.array([0.0, still, still + tr, still + tr + cruise, still + 2 * tr + cruise, 2 * still + 2 * tr + cruise])
    yaw = yaw0 + sign * np.array([0.0, 0.0, w * tr / 2, w * tr / 2 + w * cruise, angle, angle])
    rate = sign * np.array([0.0, 0.0, w, w, 0.0, 0.0])
    pose = np.column_stack([np.full(6, x0), np.full(6, y0), yaw])
    vel = np.column_stack([np.zeros(6), np.zeros(6), rate])
    return _checked(Knots(t, pose, vel, np.zeros((6, 3))), limits, "spin")


def random_smooth(rng: np.random.Generator, duration_s: float | None = None, mean_speed_mps: float = 0.3,
                  limits: Limits = Limits()) -> Trajectory:
    """A random, smooth drive through the arena without stops, turning as it goes.

    Waypoints at random distances and headings, passed through without stopping: each waypoint's
    velocity is the central difference of its neighbours (Catmull-Rom), its acceleration zero,
    the segments quintic. Heading wanders independently of the direction of travel (mecanum).
    If a draw breaks a limit or comes too near a wall, the speeds are lowered and it is drawn again.

    Parameters
    ----------
    rng : numpy.random.Generator
        Source of the waypoints.
    duration_s : float, optional
        Total length [s]; default 30 (2 s still at each end).
    mean_speed_mps : float
        Typical speed between waypoints [m/s].
    limits : Limits
        Motion limits.
    """
    duration = 30.0 if duration_s is None else float(duration_s)
    still = 2.0
    moving = duration - 2 * still
    if moving < 2.0:
        raise ArenalocError(f"random: duration {duration:g} s is too short (at least {2 * still + 2:g} s)")
    x0, y0, yaw0 = _start_pose(rng, jitter=True)
    reach = limits.reach_m - 0.1
    n_seg = max(2, int(round(moving / 2.0)))
    for attempt in range(40):
        scale = 0.9**attempt
        seg = rng.uniform(1.5, 2.5, n_seg)
        seg *= moving / seg.sum()
        pts = [(x0, y0)]
        yaws = [yaw0]
        for k in range(n_seg - 1):
            step = mean_speed_mps * scale * seg[k] * rng.uniform(0.6, 1.4)
            for _ in range(20):
                heading = rng.uniform(-math.pi, math.pi)
                nx, ny = pts[-1][0] + step * math.cos(heading), pts[-1][1] + step * math.sin(heading)
                if abs(nx) <= reach and abs(ny) <= reach:
                    break
            else:
                nx, ny = 0.5 * pts[-1][0], 0.5 * pts[-1][1]
            pts.append((nx, ny))
            yaws.append(yaws[-1] + rng.uniform(-1.0, 1.0) * scale * seg[k] * 0.6)
        pts.append((x0 + rng.uniform(-0.05, 0.05), y0 + rng.uniform(0.0, 0.05)))
        yaws.append(yaw0 + math.radians(rng.uniform(-10, 10)))
        t = np.concatenate([[0.0, still], still + np.cumsum(seg), [duration]])
        pose = np.array([pts[0] + (yaws[0],)] + [p + (w,) for p, w in zip(pts, yaws)] + [pts[-1] + (yaws[-1],)])
        vel = np.zeros_like(pose)
        for j in range(2, pose.shape[0] - 2):  # interior waypoints; first/last moving knots at rest
            vel[j] = (pose[j + 1] - pose[j - 1]) / (t[j + 1] - t[j - 1])
        knots = Knots(t, pose, vel, np.zeros_like(pose))
        traj = Trajectory.from_knots(knots, name="random")
        if not traj.violations(limits):
            return traj
    raise AssertionError("random: no draw within the limits")  # pragma: no cover - 40 ever smaller draws


def tour(rng: np.random.Generator, duration_s: float | None = None, arena: Arena | None = None,
         margin_m: float = 0.25, limits: Limits | None = None,
         start_pose: tuple[float, float, float] | None = None) -> Trajectory:
    """A stop-and-go tour of any arena: straight moves between random free-space waypoints, turning as it goes.

    It starts at the other scenarios' start pose where that is free space (else at a random free
    point). Each waypoint lies at least ``margin_m`` from every wall and so does every point of the
    straight move to it (checked every 2 cm with :meth:`arenaloc.arena.Arena.contains`), so the
    tour never leaves a polygon arena or touches an obstacle. Moves are minimum-jerk, rest to
    rest (the robot drives straight, possibly sideways, and turns by up to 120 degrees on the way).

    Parameters
    ----------
    rng : numpy.random.Generator
        Source of the waypoints, turns and pauses.
    duration_s : float, optional
        Total length [s] (moves and pauses are time-scaled to fill it); default: 60 s worth of
        moves at their own speeds (the plan's own length, 55-90 s).
    arena : Arena, optional
        Where the robot may go; default the shipped square.
    margin_m : float
        Smallest distance of the robot centre from a wall [m].
    limits : Limits, optional
        Motion limits; default :class:`Limits` with the arena's bounding box.
    start_pose : (x_m, y_m, yaw_rad), optional
        Where to start instead (e.g. a random pose for global localization); must be free space.
    """
    arena = arena if arena is not None else Arena.rectangle(-1.2, 1.2, -1.2, 1.2)
    x0, x1, y0, y1 = arena.bounds
    half = max(abs(x0), abs(x1), abs(y0), abs(y1))
    limits = limits if limits is not None else Limits(arena_half_m=half + margin_m, wall_margin_m=margin_m / 2)
    duration = 60.0 if duration_s is None else float(duration_s)

    def free_point() -> tuple[float, float]:
        for _ in range(10_000):
            x, y = rng.uniform(x0, x1), rng.uniform(y0, y1)
            if arena.contains(x, y, margin_m):
                return x, y
        raise ArenalocError(f"tour: no free space {margin_m:g} m from the walls in this arena")

    def clear(a: tuple[float, float], b: tuple[float, float]) -> bool:
        n = max(2, int(math.hypot(b[0] - a[0], b[1] - a[1]) / 0.02) + 1)
        return all(arena.contains(a[0] + f * (b[0] - a[0]), a[1] + f * (b[1] - a[1]), margin_m)
                   for f in np.linspace(0.0, 1.0, n))

    # The other scenarios' start pose where it is free space, else a random free point.
    x_s, y_s, yaw_s = _start_pose(rng, jitter=True) if start_pose is None else (float(v) for v in start_pose)
    if start_pose is not None and not arena.contains(x_s, y_s, margin_m):
        raise ArenalocError(f"tour: start pose ({x_s:g}, {y_s:g}) is not {margin_m:g} m inside the arena's free space")
    if not arena.contains(x_s, y_s, margin_m):
        (x_s, y_s), yaw_s = free_point(), rng.uniform(-math.pi, math.pi)
    plan = _Plan((x_s, y_s, yaw_s), limits).then_hold(2.0, scalable=False)
    # Moves that take about two thirds of the duration at their own speeds: stretched to fill it.
    for _ in range(max(2, int(duration / 4.5))):
        here = plan.pose[:2]
        for _ in range(200):
            nxt = free_point()
            if 0.2 < math.hypot(nxt[0] - here[0], nxt[1] - here[1]) < 1.2 and clear(here, nxt):
                break
        else:
            continue
        yaw = plan.pose[2] + rng.uniform(-2.0, 2.0)
        plan = plan.then_move(x=nxt[0], y=nxt[1], yaw=yaw, speed_mps=rng.uniform(0.3, 0.5),
                              yaw_rate_radps=rng.uniform(0.5, 1.0)).then_hold(rng.uniform(0.3, 0.8))
    plan = plan.then_hold(2.0, scalable=False)
    return _checked(plan.knots(duration_s, "tour"), limits, "tour")
