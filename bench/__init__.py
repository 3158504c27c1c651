"""Benchmarks: `make bench` runs them; each prints the figures an issue names."""
