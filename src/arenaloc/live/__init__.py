"""Live localization: a robot's stream of readings in, poses out, everything recorded.

:mod:`~arenaloc.live.protocol` (the wire format), :mod:`~arenaloc.live.sources` (stdin, UDP,
TCP, serial, replay), :mod:`~arenaloc.live.loop` (the live loop, sinks, the pose query),
:mod:`~arenaloc.live.recording` (the recording), :mod:`~arenaloc.live.rehearsal` and
:mod:`~arenaloc.live.send` (a log played as a robot would).
"""
