"""Scene parameters: what values each takes (the specs of a scene file's PARAMS), the
check of a parameter dict against its table, and the ``key=value`` text a user types
(``--set``, ``--grid``, ``--zip``, a scene file run as a script) as data.

A PARAMS table maps name -> (default, unit, help, spec), spec one of :class:`Real`,
:class:`Int`, :class:`Choice`, :class:`Flag`, :class:`Text`::

    PARAMS = {"h": (4e-3, "m", "mesh size", Real(1e-5, 1.0))}
    validate(PARAMS, {"h": 2e-3})     # {"h": 0.002}; InputError naming the field otherwise
    parse_sets(["h=2e-3", "mode=dynamic"])   # {"h": 0.002, "mode": "dynamic"}

Values are parsed as data (int, float, true/false, none, text), never evaluated as code.
The bottom layer of the scene code: it imports nothing of the package but its errors.
"""
from __future__ import annotations

import difflib
import math
import re
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .errors import InputError

__all__ = ["Spec", "Real", "Int", "Choice", "Flag", "Text", "validate", "parse_value",
           "split_assignment", "parse_sets"]


# ------------------------------------------------------------------ parameter specs
class Spec:
    """What values a parameter takes; ``check`` returns the value converted, or raises."""

    none = False

    def check(self, name, value):  # pragma: no cover - interface
        raise NotImplementedError

    def describe(self) -> str:  # pragma: no cover - interface
        raise NotImplementedError

    def _none(self, name, value):
        if value is None:
            if self.none:
                return True
            raise InputError(name, f"must not be None; allowed: {self.describe()}")
        return False


@dataclass(frozen=True)
class Real(Spec):
    """A real number in [lo, hi] (None = unbounded; ``open_lo`` makes lo exclusive)."""

    lo: float | None = None
    hi: float | None = None
    open_lo: bool = False
    none: bool = False

    def check(self, name, value):
        if self._none(name, value):
            return None
        if isinstance(value, bool) or not isinstance(value, (int, float, np.integer, np.floating)):
            raise InputError(name, f"must be a number in {self.describe()} (got {value!r})")
        v = float(value)
        if not math.isfinite(v) and not (v == math.inf and self.hi == math.inf):
            raise InputError(name, f"must be finite, in {self.describe()} (got {v})")
        if self.lo is not None and (v < self.lo or (self.open_lo and v == self.lo)):
            raise InputError(name, f"must be in {self.describe()} (got {v:g})")
        if self.hi is not None and v > self.hi:
            raise InputError(name, f"must be in {self.describe()} (got {v:g})")
        return v

    def describe(self):
        lo = "-inf" if self.lo is None else f"{self.lo:g}"
        hi = "inf" if self.hi is None else f"{self.hi:g}"
        s = f"{'(' if self.open_lo or self.lo is None else '['}{lo}, {hi}{']' if self.hi is not None else ')'}"
        return s + (" or None" if self.none else "")


@dataclass(frozen=True)
class Int(Spec):
    """An integer in [lo, hi]."""

    lo: int | None = None
    hi: int | None = None
    none: bool = False

    def check(self, name, value):
        if self._none(name, value):
            return None
        if isinstance(value, (float, np.floating)) and float(value).is_integer():
            value = int(value)
        if isinstance(value, bool) or not isinstance(value, (int, np.integer)):
            raise InputError(name, f"must be an integer in {self.describe()} (got {value!r})")
        v = int(value)
        if (self.lo is not None and v < self.lo) or (self.hi is not None and v > self.hi):
            raise InputError(name, f"must be an integer in {self.describe()} (got {v})")
        return v

    def describe(self):
        lo = "-inf" if self.lo is None else str(self.lo)
        hi = "inf" if self.hi is None else str(self.hi)
        return f"[{lo}, {hi}] (integer)" + (" or None" if self.none else "")


class Choice(Spec):
    """One of a few values."""

    def __init__(self, *values, none=False):
        self.values = values
        self.none = none

    def check(self, name, value):
        if self._none(name, value):
            return None
        for v in self.values:
            if value == v and type(value) is type(v) or (isinstance(v, int) and not isinstance(value, bool)
                                                         and isinstance(value, (int, float)) and value == v):
                return v
        raise InputError(name, f"must be one of {self.describe()} (got {value!r})")

    def describe(self):
        return ", ".join(repr(v) if isinstance(v, str) else str(v) for v in self.values) + \
            (", None" if self.none else "")


@dataclass(frozen=True)
class Flag(Spec):
    """True or False."""

    def check(self, name, value):
        if isinstance(value, (bool, np.bool_)):
            return bool(value)
        raise InputError(name, f"must be true or false (got {value!r})")

    def describe(self):
        return "true, false"


@dataclass(frozen=True)
class Text(Spec):
    """A string (e.g. a file path)."""

    none: bool = True

    def check(self, name, value):
        if self._none(name, value):
            return None
        if not isinstance(value, (str, Path)):
            raise InputError(name, f"must be a string (got {value!r})")
        return str(value)

    def describe(self):
        return "a string" + (" or None" if self.none else "")


def validate(params_table: dict, given: dict) -> dict:
    """The full parameter dict: defaults of ``params_table`` updated with ``given``, checked.

    An unknown name is an InputError suggesting the nearest known one."""
    out = {}
    for name in given:
        if name not in params_table:
            near = difflib.get_close_matches(name, list(params_table), n=1, cutoff=0.5)
            hint = f"; did you mean {near[0]!r}?" if near else ""
            raise InputError(name, f"unknown parameter{hint} (known: {', '.join(params_table)})")
    for name, row in params_table.items():
        default, _unit, _help, spec = row
        value = given.get(name, default)
        out[name] = spec.check(name, value) if isinstance(spec, Spec) else value
    return out


# ------------------------------------------------------------------ key=value text
_INT = re.compile(r"^[+-]?\d+$")


def parse_value(text: str):
    """A --set value as data: int, float, bool, None or str (never evaluated as code)."""
    s = text.strip()
    low = s.lower()
    if low in ("true", "yes", "on"):
        return True
    if low in ("false", "no", "off"):
        return False
    if low in ("none", "null"):
        return None
    if _INT.match(s):
        return int(s)
    try:
        v = float(s)
    except ValueError:
        return text
    return v


def split_assignment(item: str, flag: str, form: str = "key=value"):
    """'key=text' -> (key, text), with one-line errors naming ``flag``."""
    if "=" not in item:
        raise InputError(flag, f"expected {form} (got {item!r})")
    k, v = item.split("=", 1)
    k = k.strip()
    if not k.isidentifier():
        raise InputError(flag, f"bad parameter name {k!r}")
    return k, v


def parse_sets(items, flag: str = "--set") -> dict:
    """["k=v", ...] -> {k: parsed v}."""
    out = {}
    for item in items or ():
        k, v = split_assignment(item, flag)
        out[k] = parse_value(v)
    return out
