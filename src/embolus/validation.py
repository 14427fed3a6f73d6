"""Checks of user input. Each raises ValueError or TypeError with one line that names
the parameter, the value and what is allowed; the CLI prints that line as it is."""

from __future__ import annotations

import math
import numbers


class InvalidValue(ValueError):
    """A parameter with a value outside what is allowed."""


class InvalidType(TypeError):
    """A parameter of the wrong type."""


def _describe(low, high, strict_low, strict_high) -> str:
    parts = []
    if low is not None:
        parts.append(f"{'>' if strict_low else '>='} {low:g}")
    if high is not None:
        parts.append(f"{'<' if strict_high else '<='} {high:g}")
    return "a finite number" + (" " + " and ".join(parts) if parts else "")


def check_real(name, value, low=None, high=None, *, strict_low=False, strict_high=False) -> float:
    """Return ``value`` as a float, or raise: it must be a finite real number within the bounds."""
    if isinstance(value, bool) or not isinstance(value, numbers.Real):
        raise InvalidType(f"{name} = {value!r}: must be {_describe(low, high, strict_low, strict_high)}")
    x = float(value)
    bad = not math.isfinite(x)
    bad = bad or (low is not None and (x <= low if strict_low else x < low))
    bad = bad or (high is not None and (x >= high if strict_high else x > high))
    if bad:
        raise InvalidValue(f"{name} = {value!r}: must be {_describe(low, high, strict_low, strict_high)}")
    return x


def check_int(name, value, low=None, high=None) -> int:
    """Return ``value`` as an int, or raise: it must be a whole number within [low, high]."""
    if isinstance(value, bool) or not isinstance(value, numbers.Integral):
        if isinstance(value, float) and value.is_integer():
            value = int(value)
        else:
            raise InvalidType(f"{name} = {value!r}: must be a whole number")
    x = int(value)
    if (low is not None and x < low) or (high is not None and x > high):
        allowed = " and ".join(
            p for p in (f">= {low}" if low is not None else "", f"<= {high}" if high is not None else "") if p
        )
        raise InvalidValue(f"{name} = {value!r}: must be a whole number {allowed}")
    return x


def check_choice(name, value, choices) -> str:
    if value not in choices:
        raise InvalidValue(f"{name} = {value!r}: must be one of {', '.join(map(repr, choices))}")
    return value
