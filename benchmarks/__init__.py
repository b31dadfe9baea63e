"""fluorotrack benchmarks: ``python -m benchmarks`` (or ``make bench``)."""
