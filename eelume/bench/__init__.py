"""The benchmark harness behind ``eelume bench`` (scenes and phases in :mod:`.harness`)."""

from eelume.bench.harness import compare, main, run_benchmarks, stats

__all__ = ["compare", "main", "run_benchmarks", "stats"]
