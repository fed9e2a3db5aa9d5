"""Checks shared by the parameter dataclasses: each names the field that is wrong."""

import dataclasses
import math

from wmr_control.errors import InvalidParameterError


def check_finite(owner: str, name: str, value: float) -> None:
    """Raise if ``value`` is not a finite real number."""
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise InvalidParameterError(
            f'{owner}.{name} must be a number, got {value!r} ({type(value).__name__})')
    if not math.isfinite(value):
        raise InvalidParameterError(f'{owner}.{name} must be finite, got {value!r}')


def check_range(owner: str, name: str, value: float, low: float = -math.inf,
                high: float = math.inf, low_open: bool = False,
                high_open: bool = False) -> None:
    """Raise if ``value`` is not finite or lies outside [low, high] (open ends optional)."""
    check_finite(owner, name, value)
    below = value <= low if low_open else value < low
    above = value >= high if high_open else value > high
    if below or above:
        left = '(' if low_open else '['
        right = ')' if high_open else ']'
        raise InvalidParameterError(
            f'{owner}.{name} must be in {left}{low:g}, {high:g}{right}, got {value!r}')


def check_positive(owner: str, name: str, value: float) -> None:
    """Raise unless ``value`` is finite and > 0."""
    check_range(owner, name, value, 0.0, low_open=True)


def check_non_negative(owner: str, name: str, value: float) -> None:
    """Raise unless ``value`` is finite and >= 0."""
    check_range(owner, name, value, 0.0)


def replace_checked(instance, **changes):
    """Return a copy of a frozen dataclass with ``changes``; unknown names raise clearly."""
    known = {field.name for field in dataclasses.fields(instance)}
    unknown = sorted(set(changes) - known)
    if unknown:
        raise InvalidParameterError(
            f'{type(instance).__name__} has no field(s) {", ".join(unknown)}; '
            f'known fields: {", ".join(sorted(known))}')
    return dataclasses.replace(instance, **changes)
