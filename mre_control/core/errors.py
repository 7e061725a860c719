"""Domain errors raised by the core."""
from __future__ import annotations


class ParameterError(ValueError):
    """A parameter is out of its allowed range or inconsistent with another one.

    The message names the parameter, the value and what is allowed, so a node can
    hand it back verbatim as the reason a ``set_parameters`` call was refused.
    """

    def __init__(self, name: str, value: object, allowed: str):
        super().__init__(f'{name}={value!r} is invalid: must be {allowed}')
        self.name = name
        self.value = value
        self.allowed = allowed


def require(ok: bool, name: str, value: object, allowed: str) -> None:
    """Raise :class:`ParameterError` unless ``ok``."""
    if not ok:
        raise ParameterError(name, value, allowed)


def require_finite(name: str, value: float) -> None:
    """Raise unless ``value`` is a finite real number."""
    try:
        ok = float(value) == float(value) and abs(float(value)) != float('inf')
    except (TypeError, ValueError):
        ok = False
    require(ok, name, value, 'a finite number')
