"""Benchmark scripts, run by hand (`python -m safegen.benchmarks.NAME`); never timed in tests."""
