"""Benchmarks: `make bench` runs them; each prints its figures beside the targets it checks them against."""
