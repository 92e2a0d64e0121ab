"""arenaloc: real-time 2D localization of a ground robot in a walled arena.

An 8-state Extended Kalman Filter fuses a gyroscope, an accelerometer, Time-of-Flight
rangefinders (ray cast against the arena walls) and optionally a magnetometer. See the README
for the command line and the tour of the package.
"""

__version__ = "0.1.0"
