"""What only the tests and the benchmarks use: run helpers, synthetic drives and the per-frame reference replay. Never
imported by the shipped packages."""
