"""arenaloc: real-time 2D localization of a ground robot in a walled arena.

An 8-state Extended Kalman Filter fuses a gyroscope, an accelerometer, Time-of-Flight
rangefinders (ray cast against the arena walls) and optionally a magnetometer. The documentation
site (``make docs``, pages in ``docs/``) has the command line, the configuration and the tour.
"""

__version__ = "0.1.0"
