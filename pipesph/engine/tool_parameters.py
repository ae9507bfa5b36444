"""Typed tool parameters: declared on the tool class, checked when a pipeline is built."""
from __future__ import annotations

import difflib
import math
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

_MISSING = object()

_TYPE_NAMES = {int: "an integer", float: "a number", str: "a string",
               bool: "true or false", list: "a list"}
_ITEM_NAMES = {int: "integers", float: "numbers", str: "strings", bool: "booleans"}


@dataclass
class Param:
    """One parameter of a tool.

    Parameters
    ----------
    type : int, float, str, bool or list
        Expected TOML type; an integer is accepted where a float is expected.
    default : value used when the pipeline does not set it; omit to make it required.
    units : physical units, for documentation (``"m s-1"``, ``"1"``).
    doc : one line of documentation.
    choices : allowed values (strings usually).
    check : ``(value) -> str | None``; returns what was expected when the value is bad.
    item_type : for lists, the type of the items.
    """

    type: type
    default: Any = _MISSING
    units: str = ""
    doc: str = ""
    choices: tuple | None = None
    check: Callable[[Any], str | None] | None = None
    item_type: type | None = None
    name: str = field(default="", init=False)

    def __set_name__(self, owner, name):
        self.name = name

    def __get__(self, obj, objtype=None):
        if obj is None:
            return self
        try:
            return obj._param_values[self.name]
        except (AttributeError, KeyError):
            raise AttributeError(f"parameter {self.name!r} not set") from None

    @property
    def required(self) -> bool:
        return self.default is _MISSING

    def describe_type(self) -> str:
        text = _TYPE_NAMES.get(self.type, self.type.__name__)
        if self.type is list and self.item_type is not None:
            text += f" of {_ITEM_NAMES.get(self.item_type, self.item_type.__name__)}"
        return text

    def convert(self, value: Any) -> tuple[Any, str | None]:
        """Return ``(converted, None)`` or ``(None, what_was_expected)``."""
        if isinstance(value, float) and not math.isfinite(value):
            return None, f"expected a finite number, got {value!r}"
        ok, value = _coerce(value, self.type)
        if not ok:
            return None, f"expected {self.describe_type()}, got {value!r}"
        if self.type is list and self.item_type is not None:
            items = []
            for item in value:
                ok, item = _coerce(item, self.item_type)
                if not ok:
                    return None, f"expected {self.describe_type()}, got item {item!r}"
                items.append(item)
            value = items
        if self.choices is not None and value not in self.choices:
            hint = difflib.get_close_matches(str(value), [str(c) for c in self.choices], n=1)
            extra = f" (did you mean {hint[0]!r}?)" if hint else ""
            return None, f"expected one of {', '.join(map(repr, self.choices))}, got {value!r}{extra}"
        if self.check is not None:
            problem = self.check(value)
            if problem:
                return None, f"expected {problem}, got {value!r}"
        return value, None


def _coerce(value: Any, typ: type) -> tuple[bool, Any]:
    if typ is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            return False, value
        if not math.isfinite(value):
            return False, value
        return True, float(value)
    if typ is int:
        if isinstance(value, bool) or not isinstance(value, int):
            return False, value
        return True, value
    if typ is bool:
        return isinstance(value, bool), value
    if typ is list:
        return isinstance(value, list), value
    return isinstance(value, typ), value


# Reusable checks --------------------------------------------------------------------------

def positive(value) -> str | None:
    return None if value > 0 else "a value > 0"


def non_negative(value) -> str | None:
    return None if value >= 0 else "a value >= 0"


def at_least(bound):
    def check(value):
        return None if value >= bound else f"a value >= {bound}"
    return check


def in_range(lo, hi):
    def check(value):
        return None if lo <= value <= hi else f"a value in [{lo}, {hi}]"
    return check
