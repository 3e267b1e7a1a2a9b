"""The experiment crazyflow_references (see its README.md)."""
