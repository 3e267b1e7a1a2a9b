"""Closed-loop evaluation: metrics, the Table 1 runner, the tuning sweep, the simulator demo."""
