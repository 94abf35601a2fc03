"""Adapters that touch files: configuration, calibration state, filter-tap cache."""
