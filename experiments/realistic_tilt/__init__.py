"""The experiment realistic_tilt (see its README.md)."""
