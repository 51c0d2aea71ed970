"""The benchmarks of `make bench` (run_benchmarks.py); not collected by pytest."""
