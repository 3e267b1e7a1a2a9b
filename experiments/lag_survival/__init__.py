"""The experiment lag_survival (see its README.md)."""
