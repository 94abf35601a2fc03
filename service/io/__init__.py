"""Adapters that touch files: CAN logs of every python-can format (read bounded and robust),
configuration, calibration state, filter-tap cache, event and time-series outputs, and the
guard that no output is one of the inputs (:mod:`.paths`)."""
