"""The experiment mppi_search (see its README.md)."""
