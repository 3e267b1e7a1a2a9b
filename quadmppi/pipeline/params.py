"""Helpers for the notebooks' first cell: fail at once, with a clear message, on a bad parameter."""

from __future__ import annotations

import math

from quadmppi.core.errors import ConfigError

_RULES = {
    "positive": (lambda v: isinstance(v, int | float) and not isinstance(v, bool) and math.isfinite(v) and v > 0,
                 "a finite number > 0"),
    "nonneg": (lambda v: isinstance(v, int | float) and not isinstance(v, bool) and math.isfinite(v) and v >= 0,
               "a finite number ≥ 0"),
    "count": (lambda v: isinstance(v, int) and not isinstance(v, bool) and v >= 1, "an integer ≥ 1"),
    "count0": (lambda v: isinstance(v, int) and not isinstance(v, bool) and v >= 0, "an integer ≥ 0"),
    "fraction": (lambda v: isinstance(v, int | float) and not isinstance(v, bool) and 0 <= v <= 1,
                 "a number in [0, 1]"),
}


def check_params(**specs) -> None:
    """check_params(name=(value, rule)) or name=(value, [allowed values]); raises ConfigError.

    Rules: 'positive', 'nonneg', 'count' (int ≥ 1), 'count0' (int ≥ 0), 'fraction'.
    """
    for name, (value, rule) in specs.items():
        if isinstance(rule, list | tuple):
            values = value if isinstance(value, list | tuple) else [value]
            bad = [v for v in values if v not in rule]
            if bad or not values:
                raise ConfigError(f"parameter {name}={value!r} is not allowed; choose from {list(rule)}")
            continue
        ok, allowed = _RULES[rule]
        if not ok(value):
            raise ConfigError(f"parameter {name}={value!r} is not allowed; it must be {allowed}")
