"""The experiment rational_tanh (see its README.md)."""
