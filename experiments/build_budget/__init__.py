"""The experiment build_budget (see its README.md)."""
