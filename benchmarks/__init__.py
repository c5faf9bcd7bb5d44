"""Benchmarks: `python -m benchmarks [NAME ...] [--json]` (SPEC §9).

Each module `bench_*.py` defines `run(select) -> Iterable[Figure]`; every figure is printed
beside a plain reference run in the same process, as a ratio, and against its target.
"""
