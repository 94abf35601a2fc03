"""The pure estimator core: no I/O, no clock; time comes from sample timestamps."""
