"""The experiment realistic_history_length (see its README.md)."""
