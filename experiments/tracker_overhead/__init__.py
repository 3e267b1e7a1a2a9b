"""The experiment tracker_overhead (see its README.md)."""
