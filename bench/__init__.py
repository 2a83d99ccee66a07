"""Benchmarks: `python -m bench.bus` measures the Zenoh bus against bare zenoh-python."""
