"""Benchmarks (scripts that print figures, never tests): simulator and MPPI speed."""
