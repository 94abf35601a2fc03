"""Research code: what the thesis reproduction and the benchmarks compare the product with.

Nothing the daemon, ``replay`` or any command runs imports this package; :mod:`service.core`
holds what they run. :mod:`.differentiators` are the comparison differentiators (finite
difference, least squares, Savitzky-Golay, dirty derivative, steady-state Kalman) on the
estimator's one differentiator signature (:class:`service.core.fir.StreamingDifferentiator`),
used by ``benchmarks/reproduce_thesis.py`` (``docs/results/thesis.md``).
"""
