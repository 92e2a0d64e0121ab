"""Named scenarios: a trajectory generator plus the real robot's sensor model, as one call.

>>> from arenaloc.simulation import simulate
>>> log = simulate("circuit", seed=0)            # doctest: +SKIP
>>> log.name, sorted(log.streams)                 # doctest: +SKIP
('sim_circuit_s0', ['accel', 'gyro', 'mag', 'tof1', 'tof2', 'tof3'])
"""

from __future__ import annotations

import inspect
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field, replace
from types import MappingProxyType
from typing import Any

import numpy as np

from ..config import EstimatorConfig
from ..errors import ArenalocError
from ..log import SensorLog
from . import trajectories
from .sensors import SensorModel, sense
from .trajectories import Trajectory


@dataclass(frozen=True)
class Scenario:
    """A named kind of run.

    Attributes
    ----------
    name : str
        What ``simulate`` and ``arenaloc simulate`` call it.
    description : str
        One line for help texts.
    trajectory : callable
        ``trajectory(rng, duration_s, **options) -> Trajectory``.
    sensor_options : mapping
        :class:`~arenaloc.simulation.sensors.SensorModel` fields this scenario sets (before the
        caller's options, which override them): what the scenario is about, when it is a sensor
        effect (e.g. ``vibrating_stop``'s vibration and wall hole).
    """

    name: str
    description: str
    trajectory: Callable[..., Trajectory]
    sensor_options: Mapping[str, Any] = field(default_factory=lambda: MappingProxyType({}))

    def trajectory_options(self) -> tuple[str, ...]:
        """Keyword options of this scenario's trajectory generator (beyond ``rng`` and ``duration_s``)."""
        params = inspect.signature(self.trajectory).parameters
        return tuple(p for p in params if p not in ("rng", "duration_s"))


#: Vibration of ``vibrating_stop`` while its motors are powered: the figures of the stop seen
#: on a real log (accelerometer std 0.5-0.6 m/s^2, gyro std 0.03-0.05 rad/s; see issue 16).
VIBRATING_STOP_ACCEL_MPS2 = 0.55
VIBRATING_STOP_GYRO_RADPS = 0.04

#: The scenarios by name (read-only).
SCENARIOS: Mapping[str, Scenario] = MappingProxyType({
    s.name: s for s in (
        Scenario("circuit", "task 2: loops around the arena, 90-degree turns, varying speed (~45 s a loop)",
                 trajectories.circuit),
        Scenario("straight", "task 1: straight backwards along y from the south wall and back, with stops (~15 s)",
                 trajectories.straight),
        Scenario("spin", "turning on the spot near the centre, 5 turns at 0.8 rad/s (~44 s)", trajectories.spin),
        Scenario("random", "a random smooth drive without stops, turning as it goes (30 s)",
                 trajectories.random_smooth),
        Scenario("still", "standing still at the start pose (20 s)", trajectories.stationary),
        Scenario("tour", "stop-and-go moves between random free points of any arena, turning on the way (60 s)",
                 trajectories.tour),
        Scenario("vibrating_stop", "a stop with the motors powered (IMU vibrating) where no beam sees motion "
                 "along y (~12 s)", trajectories.vibrating_stop,
                 MappingProxyType({"rest_vibration_accel_mps2": VIBRATING_STOP_ACCEL_MPS2,
                                   "rest_vibration_gyro_radps": VIBRATING_STOP_GYRO_RADPS,
                                   "wall_holes": (("north", trajectories.VIBRATING_STOP_XY[0], 0.3),)})),
    )
})


def _unknown(scenario: str) -> ArenalocError:
    return ArenalocError(f"unknown scenario {scenario!r}; valid scenarios: {', '.join(SCENARIOS)}")


def _spec(scenario: str, seed: int, duration_s: float | None) -> Scenario:
    spec = SCENARIOS.get(scenario)
    if spec is None:
        raise _unknown(scenario)
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
        raise ArenalocError(f"seed must be a whole number >= 0, got {seed!r}")
    if duration_s is not None and not (np.isfinite(duration_s) and duration_s > 0):
        raise ArenalocError(f"duration must be a positive number of seconds, got {duration_s!r}")
    return spec


def _generators(seed: int) -> tuple[np.random.Generator, np.random.Generator]:
    """Independent generators for the trajectory and for the sensors, from one seed."""
    traj_rng, sensor_rng = np.random.default_rng(int(seed)).spawn(2)
    return traj_rng, sensor_rng


def trajectory(scenario: str, seed: int = 0, duration_s: float | None = None, **options: Any) -> Trajectory:
    """The true trajectory that :func:`simulate` uses for the same scenario, seed and options.

    Parameters
    ----------
    scenario, seed, duration_s
        As for :func:`simulate`.
    **options
        Options of the scenario's trajectory generator (sensor-model options are ignored here).

    Returns
    -------
    Trajectory
        Sampled at 200 Hz of physical time; :meth:`Trajectory.at` gives other times (e.g. a
        log's ``clock_s``).
    """
    spec = _spec(scenario, seed, duration_s)
    keys = set(spec.trajectory_options())
    unknown = [k for k in options if k not in keys and k not in SensorModel.option_names() and k != "model"]
    if unknown:
        raise ArenalocError(f"{scenario}: unknown option(s) {', '.join(sorted(unknown))}; trajectory options: "
                            f"{', '.join(spec.trajectory_options()) or 'none'}; or any SensorModel field")
    return spec.trajectory(_generators(seed)[0], duration_s, **{k: v for k, v in options.items() if k in keys})


def simulate(scenario: str, seed: int = 0, duration_s: float | None = None, **options: Any) -> SensorLog:
    """Simulate a run of the real robot: trajectory, sensors, ground truth.

    Parameters
    ----------
    scenario : str
        One of :data:`SCENARIOS` (``circuit``, ``straight``, ``spin``, ``random``, ``still``, ``tour``,
        ``vibrating_stop``).
    seed : int
        Seed of everything random (trajectory details, packet losses, noise); the same seed and
        options give an identical log.
    duration_s : float, optional
        Length of the run in physical time [s]; default: the scenario's own. The moves are
        time-scaled to fit; a duration too short for the robot's limits is an error.
    **options
        Fields of :class:`~arenaloc.simulation.sensors.SensorModel` (e.g.
        ``wall_holes=EXAMPLE_HOLES``, ``gt_glitches=True``, ``imu_packet_loss=0``), options of the
        scenario's trajectory generator (e.g. ``laps=2`` for ``straight``), or ``model=`` a whole
        SensorModel to start from. A scenario's own sensor settings
        (:attr:`Scenario.sensor_options`, e.g. ``vibrating_stop``'s vibration and wall hole) apply
        first; options override them.

    Returns
    -------
    SensorLog
        Named ``sim_<scenario>_s<seed>``, with streams ``accel``, ``gyro``, ``mag``, ``tof1..3``,
        ground truth, ``clock_s`` and meta ``format=simulated``, ``scenario``, ``seed``.

    Raises
    ------
    ArenalocError
        Unknown scenario or option, impossible duration or option value.
    """
    spec = _spec(scenario, seed, duration_s)
    options = dict(options)
    model = options.pop("model", None) or SensorModel()
    if not isinstance(model, SensorModel):
        raise ArenalocError(f"model must be a SensorModel, got {type(model).__name__}")
    options = {**spec.sensor_options, **options}
    model_keys = set(SensorModel.option_names())
    trajectory_keys = set(spec.trajectory_options())
    unknown = [k for k in options if k not in model_keys and k not in trajectory_keys]
    if unknown:
        raise ArenalocError(f"{scenario}: unknown option(s) {', '.join(sorted(unknown))}; trajectory options: "
                            f"{', '.join(spec.trajectory_options()) or 'none'}; or any SensorModel field")
    try:
        model = replace(model, **{k: v for k, v in options.items() if k in model_keys})
    except TypeError as exc:  # a wrongly typed value that the model's checks trip over
        raise ArenalocError(f"sensor model: {exc}") from None
    traj_rng, sensor_rng = _generators(seed)
    traj = spec.trajectory(traj_rng, duration_s, **{k: v for k, v in options.items() if k in trajectory_keys})
    return sense(traj, model, sensor_rng, name=log_name(scenario, seed),
                 meta={"scenario": scenario, "seed": str(int(seed))})


def log_name(scenario: str, seed: int) -> str:
    """``sim_<scenario>_s<seed>``: the name of :func:`simulate`'s log (known before it is simulated,
    so that its output is checked first)."""
    return f"sim_{scenario}_s{int(seed)}"


def sensor_model_from_config(config: EstimatorConfig, base: SensorModel | None = None) -> SensorModel:
    """The real robot's sensor model with a config's rangefinders and arena.

    Each of ``config.tof.sensors`` becomes a simulated rangefinder with its name, angle, lever
    arm, noise and latency (the largest latency, as the sensors update together); the beams see
    the walls of ``config.arena`` (:meth:`arenaloc.arena.Arena.from_config`). The IMU and the
    ground truth keep ``base``'s figures (default: the real robot's).
    """
    from ..arena import Arena

    base = base if base is not None else SensorModel()
    sensors = config.tof.sensors
    if not sensors:
        raise ArenalocError("config has no tof.sensors to simulate")
    walls = Arena.from_config(config.arena).walls
    try:
        return replace(base, tof_angles_deg=tuple(s.angle_deg for s in sensors),
                       tof_levers_m=tuple((s.lever_x_m, s.lever_y_m) for s in sensors),
                       tof_names=tuple(s.stream for s in sensors), tof_noises_m=tuple(s.noise_m for s in sensors),
                       tof_latency_s=max(s.latency_s for s in sensors),
                       walls=tuple(tuple(float(v) for v in w) for w in walls), wall_holes=())
    except TypeError as exc:  # pragma: no cover - the config is validated
        raise ArenalocError(f"sensor model: {exc}") from None


def simulate_config(config: EstimatorConfig, scenario: str = "tour", seed: int = 0, duration_s: float | None = None,
                    **options: Any) -> SensorLog:
    """Rehearse a user's robot: :func:`simulate` with the config's rangefinders and arena.

    ``tour`` drives anywhere in the config's arena (polygon and obstacles included); the other
    scenarios are laid out for the shipped square and are refused for an arena with an outline.
    """
    from ..arena import Arena

    if scenario != "tour" and config.arena.outline:
        raise ArenalocError(f"scenario {scenario!r} is laid out for the shipped square arena; use 'tour' for "
                            "an arena with an outline")
    if scenario == "tour":
        options.setdefault("arena", Arena.from_config(config.arena))
    return simulate(scenario, seed=seed, duration_s=duration_s, model=sensor_model_from_config(config), **options)
