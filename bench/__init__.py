"""drivelab benchmarks: `make bench` (python -m bench). Medians over repeats, side by side."""
