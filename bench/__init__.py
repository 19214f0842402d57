"""drivelab benchmarks: `make bench` (python -m bench). Medians over repeats, side by side."""

#: float32 matmul precision pinned on both sides of every peer bench (bench.dreamer, bench.sac)
MATMUL_PRECISION = "highest"
