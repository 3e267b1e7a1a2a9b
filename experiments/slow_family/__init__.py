"""The experiment slow_family (see its README.md)."""
