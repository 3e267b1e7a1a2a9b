"""The experiment realistic_onpolicy (see its README.md)."""
