"""Benchmarks of the dtguided engine (``python -m benchmarks``); see RESULTS.md."""
