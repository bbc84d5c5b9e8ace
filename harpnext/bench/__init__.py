"""Benchmarking: timings in the paper's Table I form, the classical CPU pre-processing it compares
against, and a built-in generator of LiDAR-like scans."""
