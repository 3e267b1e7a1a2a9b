"""The experiment realistic_effects (see its README.md)."""
