"""The report: figures, tables beside the paper, provenance, checks of the rendered page."""
