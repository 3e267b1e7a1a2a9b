"""The experiment step_floor (see its README.md)."""
