"""Benchmarks of the project's performance budgets (benchmarks/README.md): `python -m benchmarks` prints the
figures table."""
