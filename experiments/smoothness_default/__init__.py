"""The experiment smoothness_default (see its README.md)."""
