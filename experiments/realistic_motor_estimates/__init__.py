"""The experiment realistic_motor_estimates (see its README.md)."""
