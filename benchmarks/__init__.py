"""Benchmarks of DESIGN section 8: `python -m benchmarks` prints the figures table."""
