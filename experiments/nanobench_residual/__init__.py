"""The experiment nanobench_residual (see its README.md)."""
