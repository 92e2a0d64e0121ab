"""The simulator: smooth robot trajectories, the real robot's sensor flaws, named scenarios.

Pure: numpy and scipy only, no files, no plots. :func:`simulate` is the one call most users
need; :mod:`.trajectories` and :mod:`.sensors` hold the pieces; :func:`matched_config` is the
filter configuration that matches a sensor model (for Monte Carlo consistency checks).
"""

from .matched import matched_config
from .scenarios import SCENARIOS, Scenario, sensor_model_from_config, simulate, simulate_config, trajectory
from .sensors import EXAMPLE_HOLES, MEASURED_RANGEFINDERS, SensorModel, rotated_square, sense
from .trajectories import Limits, Trajectory

__all__ = ["EXAMPLE_HOLES", "MEASURED_RANGEFINDERS", "SCENARIOS", "Limits", "Scenario", "SensorModel", "Trajectory", "matched_config", "sense", "sensor_model_from_config", "simulate",
           "simulate_config", "rotated_square", "trajectory"]
