"""The project's exception and warning categories.

Users catch :class:`CCBFError` for anything the library raises on purpose, and filter
:class:`CCBFWarning` (tests turn it into an error) for broken assumptions of the guarantee.
"""

from __future__ import annotations

import math
import operator
from typing import Any

import numpy as np

from ccbf_marl.validation import REAL_KINDS, is_real_scalar


class CCBFError(Exception):
    """Base class of the errors this library raises on purpose."""


class ConfigError(CCBFError, ValueError):
    """A configuration value is out of its valid range (also a ``ValueError``)."""


class BarrierError(CCBFError, ValueError):
    """A barrier was declared with a property it does not have (e.g. a convex Φ claimed concave)."""


class CCBFWarning(UserWarning):
    """Base class of the library's warnings."""


class GainWarning(CCBFWarning):
    """The consensus runs with a smaller gain than the one asked for: eq. (15)'s Euler weight ``k_L·dt``
    exceeds the cap ``1/(1 + max(deg_i, deg_j))`` on some links (the guarantee is unaffected; the speed of
    the consensus is, and with it how closely a run follows the paper's continuous-time k_L)."""


class GuaranteeWarning(CCBFWarning):
    """A configuration or an event voids the forward-invariance guarantee (no theorem applies,
    a discretisation that is too coarse, an infeasible filter, a solver failure)."""


def real_number(value: Any) -> float | None:
    """``value`` as a float if it is one real number, else None.

    Real numbers: Python ``int``/``float`` (and other :class:`numbers.Real`), numpy integer and floating
    scalars, and 0-d arrays of those. Not: ``bool``/``np.bool_``, strings (even ``"0.5"``), complex, None,
    sequences. A Python int beyond float64's range gives ±inf (the checks then call it not finite).
    """
    if isinstance(value, np.ndarray):
        if value.ndim != 0 or value.dtype.kind not in REAL_KINDS:
            return None
        value = value[()]
    if not is_real_scalar(value):
        return None
    try:
        return float(value)
    except OverflowError:
        return math.inf if value > 0 else -math.inf


def check_positive(name: str, value: Any) -> float:
    """Return ``value`` as float if it is a real number (:func:`real_number`), finite and ``> 0``, else
    raise :class:`ConfigError`."""
    v = real_number(value)
    if v is None:
        raise ConfigError(f"{name} must be a positive number, got {value!r}")
    if not (v > 0.0 and v < math.inf):
        raise ConfigError(f"{name} must be finite and > 0, got {value!r}")
    return v


def check_nonnegative(name: str, value: Any) -> float:
    """Return ``value`` as float if it is a real number (:func:`real_number`), finite and ``>= 0``, else
    raise :class:`ConfigError`."""
    v = real_number(value)
    if v is None or not (0.0 <= v < math.inf):
        raise ConfigError(f"{name} must be a finite number >= 0, got {value!r}")
    return v


def check_open_unit(name: str, value: Any) -> float:
    """Return ``value`` as float if it is a real number (:func:`real_number`) in the open interval (0, 1),
    else raise :class:`ConfigError`."""
    v = real_number(value)
    if v is None:
        raise ConfigError(f"{name} must be a number in (0, 1), got {value!r}")
    if not (0.0 < v < 1.0):
        raise ConfigError(f"{name} must lie in the open interval (0, 1), got {value!r}")
    return v


def check_int(name: str, value: Any, low: int, high: int | None = None, why: str = "") -> int:
    """Return ``value`` as int if it is an integer in ``[low, high]``, else raise :class:`ConfigError`.

    Integers: Python ``int``, numpy integer scalars, 0-d integer arrays, and floats (Python or numpy) with
    an integral value (``8.0``). Not: ``bool``/``np.bool_``, strings, NaN, ±inf. ``why`` is appended to the
    message of a value above ``high`` (the reason for the bound).
    """
    if isinstance(value, np.ndarray) and value.ndim == 0 and value.dtype.kind in REAL_KINDS:
        value = value[()]
    v: int | None = None
    if isinstance(value, int | np.integer) and not isinstance(value, bool):
        v = int(value)
    elif isinstance(value, float | np.floating) and math.isfinite(value) and float(value).is_integer():
        v = int(value)
    if v is None or v < low:
        raise ConfigError(f"{name} must be an integer >= {low}, got {value!r}")
    if high is not None and v > high:
        raise ConfigError(f"{name} must be an integer in [{low}, {high}]{why}, got {value!r}")
    return v


def check_choice(name: str, value: str, choices: tuple[str, ...]) -> str:
    """Return ``value`` if it is one of ``choices`` (strings), else raise :class:`ConfigError` listing them.

    Only a ``str`` matches (a numpy array ``np.array(["disk"])`` would compare equal element-wise)."""
    if not isinstance(value, str) or value not in choices:
        raise ConfigError(f"{name} must be one of {choices}, got {value!r}")
    return value


def fixed(name: str, hint: str) -> property:
    """A read-only attribute ``name``, stored in ``_name`` when the object is built.

    For the parameters that other parts copy at construction (a compiled step, a shield's filter, a
    consensus): assigning one later would split them from the object, or be ignored, and either
    silently. Assigning raises ``AttributeError`` naming the value and ``hint`` (what to do instead)."""
    private = "_" + name

    def refuse(self, value: Any) -> None:
        raise AttributeError(f"{type(self).__name__}.{name} is fixed when it is built (it is "
                             f"{getattr(self, private)!r}; got {value!r}): {hint}")

    return property(operator.attrgetter(private), refuse, doc=f"Read-only (set when built): {hint}")
