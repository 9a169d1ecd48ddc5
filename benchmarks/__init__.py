"""Benchmarks: ``python -m benchmarks NAME``, one per area; each prints a table and
writes ``benchmarks/results/NAME.json`` with a baseline measured in the same run."""
