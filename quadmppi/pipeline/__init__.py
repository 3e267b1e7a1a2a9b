"""Running the notebooks: the papermill stage runner, parameter checks, timings."""
