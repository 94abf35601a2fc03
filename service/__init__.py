"""roadfriction: road peak-friction (µmax) classification from ABS wheel speeds during braking.

The package is split into a pure, deterministic core and thin adapters around it. The core
never reads a clock or touches a file: time comes from frame and sample timestamps.

- :mod:`service.core`: differentiator design and streaming, slip, road and normal force, the
  ground-speed observer, slip-slope tracking, fusion over wheels, calibration, classification,
  the output qualifier.
- :mod:`service.processor`: frames in, ``RoadFriction`` frames out (the one path the daemon,
  ``replay`` and ``demo`` share); :mod:`service.startup` builds it from a configuration.
- :mod:`service.can`: DBC loading, the role mapping, frame integrity, decoding and the encoder.
- :mod:`service.io`: files (logs of every python-can format in :mod:`service.io.can_log`, one
  module per format family; configuration, calibration state, tap cache, events, CSV series).
- :mod:`service.daemon`: ``roadfriction run`` under systemd (bus, loop, sd_notify, journald).
- :mod:`service.cli`: the command line, one module per command.
- :mod:`service.replay`, :mod:`service.report`, :mod:`service.scoring`: offline replay, its
  report, and scoring against the simulator's truth; :mod:`service.sim`: the simulator.
- :mod:`service.fleet`: positions and stable ids of events, a fleet's archive replayed on
  local processes or Dask, the road-friction map per H3 cell.
- :mod:`service.research`: the comparison differentiators of the thesis page and the
  benchmarks (no product module imports it).
- :mod:`service.config` (validated models), :mod:`service.errors` (typed exceptions with exit
  codes), :mod:`service.spelling` (did-you-mean for names in configs and on the command line),
  :mod:`service.data` (the shipped filter taps and DBC, package data).

Sign conventions used throughout: longitudinal velocity is positive forward; braking force,
braking slip and braking friction coefficient µ are negative.
"""

__version__ = "0.1.0"
