"""Helpers for the notebooks' first cell: fail at once, with a clear message, on a bad parameter.

``check_params(name=(value, rule), ...)`` checks every parameter and returns the checked values,
converted where the rule converts (a dict in the order given)::

    compile = check_params(K=(K, "count"), compile=(compile, "bool"))["compile"]

papermill's ``-p`` passes a value it cannot parse as a string: ``-p compile false`` gives ``"false"``
(and ``bool("false")`` is True), so the ``bool`` rule converts the usual spellings.
"""

from __future__ import annotations

import math
import os
import re
from collections.abc import Callable

from quadmppi.core.errors import ConfigError

SEED_MAX = 2**32 - 1
_TRUE = {"true", "yes", "1", "on"}
_FALSE = {"false", "no", "0", "off"}


class _Bad(Exception):
    """Raised by a converter: the value does not satisfy the rule."""


def _number(v: object) -> bool:
    return isinstance(v, int | float) and not isinstance(v, bool) and math.isfinite(v)


def _integer(v: object) -> bool:
    return isinstance(v, int) and not isinstance(v, bool)


def _check(pred: Callable[[object], bool]) -> Callable[[object], object]:
    def conv(v: object) -> object:
        if not pred(v):
            raise _Bad
        return v
    return conv


def _to_bool(v: object) -> bool:
    if isinstance(v, bool):
        return v
    if _integer(v) and v in (0, 1):
        return bool(v)
    if isinstance(v, str) and v.strip().lower() in _TRUE | _FALSE:
        return v.strip().lower() in _TRUE
    raise _Bad


def _to_path(v: object) -> str:
    if isinstance(v, os.PathLike):
        v = os.fspath(v)
    if not isinstance(v, str) or not v.strip() or "\0" in v:
        raise _Bad
    return v


def _to_numbers(v: object, n: int | None = None) -> list:
    if not isinstance(v, list | tuple) or not all(_number(x) for x in v) or (n is not None and len(v) != n):
        raise _Bad
    return list(v)


_RULES: dict[str, tuple[Callable[[object], object], str]] = {
    "positive": (_check(lambda v: _number(v) and v > 0), "a finite number > 0"),
    "nonneg": (_check(lambda v: _number(v) and v >= 0), "a finite number ≥ 0"),
    "count": (_check(lambda v: _integer(v) and v >= 1), "an integer ≥ 1"),
    "count0": (_check(lambda v: _integer(v) and v >= 0), "an integer ≥ 0"),
    "fraction": (_check(lambda v: _number(v) and 0 <= v <= 1), "a number in [0, 1]"),
    "int": (_check(_integer), "an integer"),
    "seed": (_check(lambda v: _integer(v) and 0 <= v <= SEED_MAX), f"an integer in [0, {SEED_MAX}]"),
    "bool": (_to_bool, "a boolean: True/False or one of true/false, yes/no, on/off, 1/0"),
    "str": (_check(lambda v: isinstance(v, str) and bool(v.strip())), "a non-empty string"),
    "path": (_to_path, "a non-empty path string"),
    "numbers": (_to_numbers, "a list of finite numbers"),
    "vec3": (lambda v: _to_numbers(v, 3), "a list of 3 finite numbers"),
    "device": (_check(lambda v: isinstance(v, str) and re.fullmatch(r"cpu|cuda(:\d+)?|mps", v) is not None),
               "a torch device: 'cpu', 'cuda', 'cuda:N' or 'mps'"),
}
RULES = tuple(_RULES) + tuple(f"{r}?" for r in _RULES)
"""Rule names; a trailing ``?`` also accepts None (and '' for 'path?'/'str?'), returned unchanged."""


def check_param(name: str, value: object, rule: str | list | tuple) -> object:
    """Check one parameter and return its (converted) value; raises ConfigError naming it."""
    if isinstance(rule, list | tuple):
        values = value if isinstance(value, list | tuple) else [value]
        bad = [v for v in values if v not in rule]
        if bad or not values:
            raise ConfigError(f"parameter {name}={value!r} is not allowed; choose from {list(rule)}")
        return value
    if not isinstance(rule, str) or rule.rstrip("?") not in _RULES:
        raise ConfigError(f"parameter {name}: unknown rule {rule!r}; rules: {list(_RULES)} or a list of allowed values")
    optional = rule.endswith("?")
    if optional and (value is None or (value == "" and rule.rstrip("?") in ("path", "str"))):
        return value
    conv, allowed = _RULES[rule.rstrip("?")]
    try:
        return conv(value)
    except _Bad:
        pass
    raise ConfigError(f"parameter {name}={value!r} is not allowed; it must be {allowed}"
                      + (" (or None)" if optional else ""))


def check_params(**specs: tuple[object, str | list | tuple]) -> dict[str, object]:
    """Check every ``name=(value, rule)`` or ``name=(value, [allowed values])``; raises ConfigError.

    Rules: 'positive', 'nonneg', 'count' (int ≥ 1), 'count0' (int ≥ 0), 'fraction', 'int', 'seed'
    (int in [0, 2**32 - 1]), 'bool' (True/False, 0/1 or the strings true/false, yes/no, on/off, 1/0 in
    any case; converted to bool), 'str' (non-empty), 'path' (non-empty; PathLike converted to str),
    'numbers' (a list of finite numbers), 'vec3' (three of them), 'device'; any rule with a trailing
    '?' also accepts None. A list of allowed values accepts one of them or a non-empty list of them.
    Returns ``{name: checked value}`` (converted for 'bool', 'path', 'numbers', 'vec3').
    """
    return {name: check_param(name, value, rule) for name, (value, rule) in specs.items()}
