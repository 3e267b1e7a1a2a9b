"""The experiment realistic_velocity_slope (see its README.md)."""
