"""The project's exception and warning categories.

Users catch :class:`CCBFError` for anything the library raises on purpose, and filter
:class:`CCBFWarning` (tests turn it into an error) for broken assumptions of the guarantee.
"""

from __future__ import annotations


class CCBFError(Exception):
    """Base class of the errors this library raises on purpose."""


class ConfigError(CCBFError, ValueError):
    """A configuration value is out of its valid range (also a ``ValueError``)."""


class BarrierError(CCBFError, ValueError):
    """A barrier was declared with a property it does not have (e.g. a convex Φ claimed concave)."""


class CCBFWarning(UserWarning):
    """Base class of the library's warnings."""


class GuaranteeWarning(CCBFWarning):
    """A configuration or an event voids the forward-invariance guarantee (no theorem applies,
    a discretisation that is too coarse, an infeasible filter, a solver failure)."""


def check_positive(name: str, value: float) -> float:
    """Return ``value`` as float if it is finite and ``> 0``, else raise :class:`ConfigError`."""
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise ConfigError(f"{name} must be a positive number, got {value!r}") from None
    if not (v > 0.0 and v < float("inf")):
        raise ConfigError(f"{name} must be finite and > 0, got {value!r}")
    return v


def check_open_unit(name: str, value: float) -> float:
    """Return ``value`` as float if it lies in the open interval (0, 1), else raise :class:`ConfigError`."""
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise ConfigError(f"{name} must be a number in (0, 1), got {value!r}") from None
    if not (0.0 < v < 1.0):
        raise ConfigError(f"{name} must lie in the open interval (0, 1), got {value!r}")
    return v


def check_choice(name: str, value: str, choices: tuple[str, ...]) -> str:
    """Return ``value`` if it is one of ``choices``, else raise :class:`ConfigError` listing them."""
    if value not in choices:
        raise ConfigError(f"{name} must be one of {choices}, got {value!r}")
    return value
