"""Benchmarks: `qmhil bench allocation|run`."""
