"""Type and finiteness checks of config dataclasses, shared by every config of the project.

Range checks (``K ≥ 1``, ``lam > 0``, …) stay with each config: they are its own rules. What every
config has in common is that a number field must hold a number, and a finite one: ``x < 0`` is
False for NaN, so without this check NaN passes a range test and silently poisons every cost,
weight or loss computed from it.
"""

from __future__ import annotations

import dataclasses
import math
import numbers
import types
import typing
from collections.abc import Iterable

import numpy as np

from quadmppi.core.errors import ConfigError

__all__ = ["check_fields"]


def check_fields(obj: object, allow_inf: Iterable[str] = ()) -> None:
    """Raise :class:`ConfigError` if a number field of the dataclass ``obj`` holds a bad value.

    Every field whose annotation mentions ``float`` or ``int`` (alone, in a union such as
    ``float | None`` or ``str | tuple[float, ...]``, or as the items of ``tuple[...]`` /
    ``list[...]``) is checked against that annotation:

    * a float (or an item of a tuple, list or array of floats) that is NaN or ±inf is rejected
      (name a field in ``allow_inf`` where ±inf is meaningful, e.g. "no limit"; NaN never is);
    * a ``bool`` where a number is wanted is rejected (``True`` is an ``int`` to Python, never a
      gain or a weight);
    * a ``str`` where a number is wanted is rejected, unless the annotation allows ``str``;
    * an ``int`` field takes an integer only (not 3.0); a ``float`` field takes ints and floats,
      numpy scalars included; ``tuple[...]``/``list[...]`` fields take tuples, lists or arrays.

    Fields without a number in their annotation (``str``, ``bool``, paths, …) are not checked. The
    message names the class, the field, the bad value and what the annotation allows, e.g.
    ``MPPIConfig.lam=nan is not allowed: it must be a finite number``.

    Call it first in ``__post_init__`` of a frozen dataclass that uses
    ``from __future__ import annotations`` (the annotations are resolved with
    :func:`typing.get_type_hints`), then do the config's own range checks::

        @dataclass(frozen=True)
        class TrainConfig:
            lr: float = 1e-3
            epochs: int = 10
            clip: float | None = None

            def __post_init__(self) -> None:
                check_fields(self)
                if self.lr <= 0:
                    raise ConfigError(f"TrainConfig.lr={self.lr!r} must be > 0")
    """
    if not dataclasses.is_dataclass(obj) or isinstance(obj, type):
        raise TypeError(f"check_fields needs a dataclass instance, got {obj!r}")
    cls = type(obj).__name__
    try:
        hints = typing.get_type_hints(type(obj))
    except Exception:  # an annotation that cannot be resolved: check finiteness by value only
        hints = {}
    allow_inf = set(allow_inf)
    unknown = allow_inf - {f.name for f in dataclasses.fields(obj)}
    if unknown:
        raise TypeError(f"check_fields: allow_inf names no field of {cls}: {sorted(unknown)}")
    for f in dataclasses.fields(obj):
        value = getattr(obj, f.name)
        ann = hints.get(f.name)
        inf_ok = f.name in allow_inf
        if ann is not None and _mentions_number(ann):
            if not _fits(value, ann, inf_ok):
                odd = _first_odd(value, inf_ok) if isinstance(value, _SEQUENCES + (np.ndarray,)) else None
                found = f" (it holds {odd!r})" if odd is not None else ""
                raise ConfigError(f"{cls}.{f.name}={value!r} is not allowed{found}: it must be "
                                  f"{_describe(ann, inf_ok)}")
        elif ann is None:
            odd = _first_odd(value, inf_ok, numbers_only=True)
            if odd is not None:
                raise ConfigError(f"{cls}.{f.name}={value!r} is not allowed (it holds {odd!r}): numbers must be "
                                  "finite")


# -- annotation analysis -------------------------------------------------------------------------
_UNION_TYPES = (typing.Union, types.UnionType)
_SEQUENCES = (tuple, list)


def _mentions_number(ann: object) -> bool:
    if ann is bool:
        return False
    if ann in (float, int):
        return True
    origin = typing.get_origin(ann)
    if origin in _UNION_TYPES or origin in _SEQUENCES:
        return any(_mentions_number(a) for a in typing.get_args(ann) if a is not Ellipsis)
    return False


def _item_annotations(ann: object, n: int) -> list:
    """The annotation of each of n items of a tuple[...] / list[...] annotation (None: unchecked)."""
    args = [a for a in typing.get_args(ann) if a is not Ellipsis]
    if not args:
        return [None] * n
    if typing.get_origin(ann) is list or Ellipsis in typing.get_args(ann) or len(args) != n:
        return [args[0]] * n
    return args


def _describe(ann: object, inf_ok: bool, plural: bool = False) -> str:
    """What ``ann`` allows, in words ('a finite number', 'a tuple of 3 finite numbers', …)."""
    def word(one: str, many: str) -> str:
        return many if plural else one
    if ann is type(None):
        return "None"
    if ann is float:
        if inf_ok:
            return word("a number other than NaN", "numbers other than NaN")
        return word("a finite number", "finite numbers")
    if ann is int:
        return word("an integer", "integers")
    if ann is str:
        return word("a string", "strings")
    if ann is bool:
        return "True or False"
    origin = typing.get_origin(ann)
    if origin in _UNION_TYPES:
        return " or ".join(dict.fromkeys(_describe(a, inf_ok, plural) for a in typing.get_args(ann)))
    if origin in _SEQUENCES:
        args = typing.get_args(ann)
        kind = word("a tuple", "tuples") if origin is tuple else word("a list", "lists")
        if not args:
            return kind
        fixed = origin is tuple and Ellipsis not in args
        if fixed and len(set(args)) != 1:
            return f"{kind} of ({', '.join(_describe(a, inf_ok) for a in args)})"
        n = f"{len(args)} " if fixed else ""
        return f"{kind} of {n}{_describe(args[0], inf_ok, plural=True)}"
    return getattr(ann, "__name__", str(ann))


# -- value checks ----------------------------------------------------------------------------------
def _is_bool(v: object) -> bool:
    return isinstance(v, bool | np.bool_)


def _fits(value: object, ann: object, inf_ok: bool) -> bool:
    """Whether ``value`` fits ``ann`` as far as numbers go (types this check does not know: yes)."""
    if ann is None or ann is typing.Any:
        return True
    origin = typing.get_origin(ann)
    if origin in _UNION_TYPES:
        return any(_fits(value, a, inf_ok) for a in typing.get_args(ann))
    if ann is type(None):
        return value is None
    if ann is str:
        return isinstance(value, str)
    if ann is bool:
        return _is_bool(value)
    if ann is float:
        if _is_bool(value) or not isinstance(value, numbers.Real):
            return False
        return not (math.isnan(value) or (math.isinf(value) and not inf_ok))
    if ann is int:
        return isinstance(value, numbers.Integral) and not _is_bool(value)
    if origin in _SEQUENCES:
        if not isinstance(value, _SEQUENCES + (np.ndarray,)) or (isinstance(value, np.ndarray) and value.ndim == 0):
            return False
        items = list(value)
        return all(a is None or _fits(v, a, inf_ok) for v, a in zip(items, _item_annotations(ann, len(items)),
                                                                     strict=True))
    return True  # a type this check does not know (a class, a path, …): not judged here


def _first_odd(value: object, inf_ok: bool, numbers_only: bool = False) -> object | None:
    """The first NaN/inf number, bool or string (depth first) in nested tuples/lists/arrays, else None.

    With ``numbers_only`` only NaN/inf count.
    """
    if isinstance(value, np.generic):
        value = value.item()
    if _is_bool(value) or isinstance(value, str):
        return None if numbers_only else value
    if isinstance(value, numbers.Real):
        v = float(value)
        return value if math.isnan(v) or (math.isinf(v) and not inf_ok) else None
    if isinstance(value, _SEQUENCES + (np.ndarray,)) and not (isinstance(value, np.ndarray) and value.ndim == 0):
        for v in value:
            odd = _first_odd(v, inf_ok, numbers_only)
            if odd is not None:
                return odd
    return None
