"""Benchmarks (not timed tests)."""
