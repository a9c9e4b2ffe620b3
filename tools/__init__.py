"""Benchmarks, checks and rigs run from the repository root as ``python -m tools.NAME``
(``make bench``, ``make test-determinism``, ...); importable by the tests as ``tools.NAME``.
Not installed with the distribution."""
