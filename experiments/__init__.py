"""The project's measurements, one folder per question (``python -m experiments.<folder>.run --help``)."""
