"""roadfriction: road peak-friction (µmax) classification from ABS wheel speeds during braking.

The package is split into a pure, deterministic core (:mod:`service.core`: differentiator design
and application, vehicle physics, slip-slope tracking, classification) and thin adapters
(:mod:`service.io`: configuration and state files, filter-tap cache; :mod:`service.cli`: the
command line). The core never reads a clock or touches a file: time comes from sample timestamps.

Sign conventions used throughout: longitudinal velocity is positive forward; braking force,
braking slip and braking friction coefficient µ are negative.
"""

__version__ = "0.1.0"
