"""The experiment realistic_pipeline (see its README.md)."""
