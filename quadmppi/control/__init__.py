"""Controllers: PID baseline and MPPI."""
