"""The experiment realistic_ensemble (see its README.md)."""
