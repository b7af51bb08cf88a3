"""Benchmarks and validations that run from a source checkout (not part of the installed ``rgbt`` wheel)."""
