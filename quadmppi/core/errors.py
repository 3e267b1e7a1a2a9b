"""Project-wide exception types."""


class ConfigError(ValueError):
    """A parameter, config field or input has a bad value; the message names it and what is allowed."""
